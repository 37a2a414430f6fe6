//! A `VecEnv` as the learner's `VecEnvironment`: the in-process yardstick
//! (the learner process feeds the same trait from shared memory).

use std::path::Path;

use pedigree_learn::checkpoint;
use pedigree_learn::log::column;
use pedigree_learn::runner::{
    Curricula, EnvStepBuffers, SavedEpisodes, SegmentStep, VecEnvironment,
};
use pedigree_learn::{EnvSpec, LearnError};
use pedigree_proto::{EnvConfig, RecentEnds};
use pedigree_sim::{EnvSnapshot, StepBuffers, VecEnv};

/// A local `VecEnv` with its terrain-id buffer.
pub struct SimEnv {
    /// The envs.
    pub env: VecEnv,
    terrain_id: Vec<u32>,
    /// Why the last episodes ended (`episode/ended/<cause>`).
    recent_ends: RecentEnds,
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
            recent_ends: RecentEnds::default(),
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
                    terminated: out.terminated,
                    truncated: out.truncated,
                    terrain_id: &mut self.terrain_id,
                    final_obs: None,
                },
            )
            .map(|summary| {
                self.recent_ends.remember(&summary.ends);
                SegmentStep::Stepped(0)
            })
            .map_err(|e| LearnError::Env(e.to_string()))
    }
}

impl Curricula for SimEnv {
    fn restart(&mut self, epoch: u64) -> Result<(), LearnError> {
        self.env.restart(epoch);
        Ok(())
    }

    fn save_episodes(
        &mut self,
        dir: &Path,
        stem: &str,
    ) -> Result<Option<SavedEpisodes>, LearnError> {
        let file = checkpoint::write_file_ref(dir, &format!("{stem}.sim"), &self.env.save_state())?;
        Ok(Some(SavedEpisodes {
            files: vec![file],
            index: serde_json::Value::Null,
        }))
    }

    fn load_episodes(
        &mut self,
        dir: &Path,
        saved: &SavedEpisodes,
    ) -> Result<Vec<Option<usize>>, LearnError> {
        let [file] = &saved.files[..] else {
            return Err(LearnError::TrainState(format!(
                "episodes: {} files, an in-process run writes one",
                saved.files.len()
            )));
        };
        let bytes = checkpoint::read_file_ref(dir, dir, file)?;
        self.env
            .load_state(&bytes)
            .map_err(|e| LearnError::Checkpoint {
                path: dir.join(&file.file),
                message: e.to_string(),
            })?;
        Ok((0..self.env.num_envs()).map(Some).collect())
    }

    fn state(&self) -> serde_json::Value {
        serde_json::json!({
            "envs": self.env.snapshot(),
            "recent_ends": self.recent_ends,
        })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), LearnError> {
        let bad =
            |e: serde_json::Error| LearnError::Env(format!("env state in the checkpoint: {e}"));
        // Checkpoints before the window was kept hold the snapshots alone.
        let (snaps, recent) = match state.get("envs") {
            Some(envs) => (envs.clone(), state.get("recent_ends").cloned()),
            None => (state.clone(), None),
        };
        let snaps: Vec<EnvSnapshot> = serde_json::from_value(snaps).map_err(bad)?;
        if let Some(r) = recent {
            self.recent_ends = serde_json::from_value(r).map_err(bad)?;
        }
        self.env
            .restore(&snaps)
            .map_err(|e| LearnError::Env(format!("env state in the checkpoint: {e}")))
    }

    fn metrics(&self) -> Vec<(String, f64)> {
        let mut m = self.recent_ends.metrics();
        for s in self.env.terrain_scores() {
            let name = s.genome.label();
            m.push((
                column::terrain(&name, column::MEDIAN_D),
                s.median_distance as f64,
            ));
            m.push((
                column::terrain(&name, column::FETCHES_PER_EPISODE),
                s.fetches_per_episode as f64,
            ));
            if self.env.config().task.terrain_levels.enabled() {
                m.push((
                    column::terrain(&name, column::DIFFICULTY),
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

#[cfg(test)]
mod tests {
    use super::*;
    use pedigree_proto::EpisodeEnd;

    /// `episode/ended/<cause>` of `env`'s metrics, by cause name.
    fn ended(env: &SimEnv) -> Vec<(String, f64)> {
        env.metrics()
            .into_iter()
            .filter_map(|(k, v)| Some((k.strip_prefix("episode/ended/")?.to_string(), v)))
            .collect()
    }

    /// Steps `env` with every action `action` until `episodes` more
    /// episodes have ended.
    fn run_episodes(env: &mut SimEnv, action: f32, episodes: u32) {
        let n = env.num_envs();
        let actions = vec![action; n * env.spec().action_dim];
        let mut obs = vec![0.0; n * env.spec().obs_dim];
        let (mut reward, mut terminated, mut truncated) = (vec![0.0; n], vec![0; n], vec![0; n]);
        let mut ended = 0;
        for _ in 0..100_000 {
            env.wait_step(
                &actions,
                EnvStepBuffers {
                    obs: &mut obs,
                    reward: &mut reward,
                    terminated: &mut terminated,
                    truncated: &mut truncated,
                },
            )
            .unwrap();
            ended += terminated
                .iter()
                .chain(&truncated)
                .map(|&f| f as u32)
                .sum::<u32>();
            if ended >= episodes {
                return;
            }
        }
        panic!("{ended} of {episodes} episodes ended");
    }

    #[test]
    fn metrics_say_how_the_last_hundred_episodes_ended() {
        let mut cfg = EnvConfig {
            num_envs: 2,
            terrains: vec!["flat:0".parse().unwrap()],
            ..EnvConfig::default()
        };
        cfg.task.episode_s = 1.0;
        let mut env = SimEnv::new(cfg, 1).unwrap();
        let names: Vec<String> = ended(&env).into_iter().map(|(k, _)| k).collect();
        let all: Vec<&str> = EpisodeEnd::ALL.iter().map(|e| e.name()).collect();
        assert_eq!(names, all, "a column per cause from the start");
        assert!(
            ended(&env).iter().all(|(_, v)| v.is_nan()),
            "no episode yet"
        );

        // Standing still, every episode runs to its time limit.
        run_episodes(&mut env, 0.0, 4);
        for (cause, v) in ended(&env) {
            let want = if cause == "time_limit" { 1.0 } else { 0.0 };
            assert_eq!(v, want, "{cause}");
        }
        // Driven to the ends of their ranges, the legs fold and every
        // episode ends early; after 100 of them the standing ones are out
        // of the window.
        run_episodes(&mut env, 10.0, 2);
        let mixed = ended(&env);
        let limit = mixed.iter().find(|(k, _)| k == "time_limit").unwrap().1;
        assert!(limit < 1.0 && limit > 0.0, "{mixed:?}");
        run_episodes(&mut env, 10.0, 100);
        let folded = ended(&env);
        assert_eq!(folded[0], ("time_limit".to_string(), 0.0), "{folded:?}");
        let sum: f64 = folded.iter().map(|(_, v)| v).sum();
        assert!((sum - 1.0).abs() < 1e-9, "{folded:?}");
    }
}
