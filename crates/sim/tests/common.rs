//! Helpers shared by the simulator's integration tests.
#![allow(dead_code)]

use pedigree_proto::{EnvConfig, TerrainGenome};
use pedigree_sim::{EnvSnapshot, StepOutputs, StepSummary, VecEnv};

/// A VecEnv with its outputs.
pub struct Rollout {
    /// The envs.
    pub env: VecEnv,
    /// Their last step's outputs (observations of the first step at start).
    pub out: StepOutputs,
}

impl Rollout {
    /// Builds the envs of `cfg` and observes them.
    pub fn new(cfg: EnvConfig) -> Rollout {
        let env = VecEnv::new(cfg).expect("valid config");
        let mut out = StepOutputs::for_env(&env);
        env.observe(&mut out.obs).unwrap();
        Rollout { env, out }
    }

    /// Steps every env with `actions` (envs × action dim, row-major).
    pub fn step(&mut self, actions: &[f32]) -> StepSummary {
        self.env
            .step(actions, self.out.buffers())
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

/// Runs `cfg`'s envs 30 noisy steps, snapshots them and restarts them at
/// epoch 7; builds a second `VecEnv` from the snapshot at the same epoch
/// (checking it holds the same state); then steps both 30 more steps with
/// the same actions. Returns (the original, the restored, the snapshot).
pub fn replay_from_snapshot(cfg: EnvConfig) -> (Rollout, Rollout, Vec<EnvSnapshot>) {
    let mut a = Rollout::new(cfg.clone());
    let mut state = 4u64;
    let mut actions = vec![0.0; cfg.num_envs * a.env.action_dim()];
    for _ in 0..30 {
        noise(&mut state, &mut actions);
        a.step(&actions);
    }
    let snap = a.env.snapshot();
    a.env.restart(7);
    // A fresh VecEnv given the snapshot and the same epoch is the same env.
    let mut b = Rollout::new(cfg);
    b.env.restore(&snap).unwrap();
    b.env.restart(7);
    assert_eq!(b.env.snapshot(), snap);
    let save = state;
    for _ in 0..30 {
        noise(&mut state, &mut actions);
        a.step(&actions);
    }
    state = save;
    for _ in 0..30 {
        noise(&mut state, &mut actions);
        b.step(&actions);
    }
    (a, b, snap)
}
