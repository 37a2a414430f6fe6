//! Helpers shared by the simulator's integration tests.
#![allow(dead_code)]

use pedigree_proto::{EnvConfig, TerrainGenome};
use pedigree_sim::{StepBuffers, StepSummary, VecEnv};

/// Buffers for stepping a VecEnv.
pub struct Rollout {
    pub env: VecEnv,
    pub obs: Vec<f32>,
    pub reward: Vec<f32>,
    pub done: Vec<u8>,
    pub truncated: Vec<u8>,
    pub terrain_id: Vec<u32>,
}

impl Rollout {
    pub fn new(cfg: EnvConfig) -> Rollout {
        let env = VecEnv::new(cfg).expect("valid config");
        let b = env.num_envs();
        let mut r = Rollout {
            obs: vec![0.0; b * env.obs_dim()],
            reward: vec![0.0; b],
            done: vec![0; b],
            truncated: vec![0; b],
            terrain_id: vec![0; b],
            env,
        };
        r.env.observe(&mut r.obs).unwrap();
        r
    }

    pub fn step(&mut self, actions: &[f32]) -> StepSummary {
        self.env
            .step(
                actions,
                StepBuffers {
                    obs: &mut self.obs,
                    reward: &mut self.reward,
                    done: &mut self.done,
                    truncated: &mut self.truncated,
                    terrain_id: &mut self.terrain_id,
                },
            )
            .expect("buffers fit")
    }
}

/// A small config on `terrains` with `envs` envs.
pub fn config(terrains: &[&str], envs: usize) -> EnvConfig {
    EnvConfig {
        num_envs: envs,
        terrains: terrains
            .iter()
            .map(|t| t.parse::<TerrainGenome>().unwrap())
            .collect(),
        ..EnvConfig::default()
    }
}

/// Deterministic pseudo-random actions in [-1, 1] (xorshift).
pub fn noise(state: &mut u64, out: &mut [f32]) {
    for x in out {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        *x = (*state >> 40) as f32 / (1u64 << 23) as f32 * 2.0 - 1.0;
    }
}
