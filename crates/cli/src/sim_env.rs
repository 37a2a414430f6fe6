//! `VecEnv` as the learner's `VecEnvironment`: the in-process yardstick
//! (the learner process will feed the same trait from shared memory).

use pedigree_learn::runner::{Curricula, EnvStepBuffers, SegmentStep, VecEnvironment};
use pedigree_learn::{EnvSpec, LearnError};
use pedigree_proto::EnvConfig;
use pedigree_sim::{EnvSnapshot, StepBuffers, VecEnv};

/// A local `VecEnv` with its terrain-id buffer.
pub struct SimEnv {
    /// The envs.
    pub env: VecEnv,
    terrain_id: Vec<u32>,
}

impl SimEnv {
    /// Builds the envs of `cfg`, stepped on `threads` threads.
    pub fn new(cfg: EnvConfig, threads: usize) -> anyhow::Result<SimEnv> {
        let mut env = VecEnv::new(cfg)?;
        env.set_threads(threads);
        let n = env.num_envs();
        Ok(SimEnv {
            env,
            terrain_id: vec![0; n],
        })
    }
}

impl VecEnvironment for SimEnv {
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }

    fn spec(&self) -> EnvSpec {
        EnvSpec::of_layout(self.env.layout())
    }

    fn observe(&mut self, obs: &mut [f32]) -> Result<(), LearnError> {
        self.env
            .observe(obs)
            .map_err(|e| LearnError::Env(e.to_string()))
    }

    fn groups(&self, ids: &mut [u32]) {
        for (id, e) in ids.iter_mut().zip(self.env.envs()) {
            *id = e.terrain_id();
        }
    }

    fn wait_step(
        &mut self,
        actions: &[f32],
        out: EnvStepBuffers<'_>,
    ) -> Result<SegmentStep, LearnError> {
        self.env
            .step(
                actions,
                StepBuffers {
                    obs: out.obs,
                    reward: out.reward,
                    done: out.terminated,
                    truncated: out.truncated,
                    terrain_id: &mut self.terrain_id,
                    final_obs: None,
                },
            )
            .map(|_| SegmentStep::Stepped(0))
            .map_err(|e| LearnError::Env(e.to_string()))
    }
}

impl Curricula for SimEnv {
    fn restart(&mut self, epoch: u64) -> Result<(), LearnError> {
        self.env.restart(epoch);
        Ok(())
    }

    fn state(&self) -> serde_json::Value {
        serde_json::to_value(self.env.snapshot()).expect("snapshots serialise")
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), LearnError> {
        let snaps: Vec<EnvSnapshot> = serde_json::from_value(state.clone())
            .map_err(|e| LearnError::Env(format!("env state in the checkpoint: {e}")))?;
        self.env
            .restore(&snaps)
            .map_err(|e| LearnError::Env(format!("env state in the checkpoint: {e}")))
    }

    fn metrics(&self) -> Vec<(String, f64)> {
        let mut m = Vec::new();
        for s in self.env.terrain_scores() {
            let name = s.genome.label();
            m.push((format!("terrain/{name}/median_d"), s.median_distance as f64));
            m.push((
                format!("terrain/{name}/fetches_per_episode"),
                s.fetches_per_episode as f64,
            ));
            if self.env.config().task.terrain_levels.enabled() {
                m.push((
                    format!("terrain/{name}/difficulty"),
                    s.mean_difficulty as f64,
                ));
            }
        }
        m
    }

    fn score(&self) -> f64 {
        let s = self.env.terrain_scores();
        s.iter().map(|t| t.median_distance as f64).sum::<f64>() / s.len().max(1) as f64
    }
}
