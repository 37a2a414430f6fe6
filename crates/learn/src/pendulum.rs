//! gymnasium's Pendulum-v1 as a [`VecEnvironment`]: the classic-control
//! sanity task for the PPO implementation (a working PPO reaches a mean
//! return better than −300 within 200k steps).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use std::path::Path;

use crate::checkpoint::{self, EnvSpec};
use crate::error::LearnError;
use crate::runner::{Curricula, EnvStepBuffers, SavedEpisodes, SegmentStep, VecEnvironment};

const MAX_SPEED: f32 = 8.0;
const MAX_TORQUE: f32 = 2.0;
const DT: f32 = 0.05;
const G: f32 = 10.0;
const M: f32 = 1.0;
const L: f32 = 1.0;
/// Pendulum-v1's time limit.
pub const EPISODE_STEPS: u32 = 200;

/// `N` pendulums with gymnasium's dynamics, reward and 200-step limit.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct Pendulum {
    /// Multiplies the reward the learner sees (not the returns reported by
    /// [`Pendulum::take_mean_return`]); 1 is gymnasium's.
    pub reward_scale: f32,
    theta: Vec<f32>,
    theta_dot: Vec<f32>,
    t: Vec<u32>,
    seed: u64,
    rng: ChaCha8Rng,
    returns: Vec<f64>,
    finished: Vec<f64>,
}

fn angle_normalize(x: f32) -> f32 {
    (x + std::f32::consts::PI).rem_euclid(2.0 * std::f32::consts::PI) - std::f32::consts::PI
}

impl Pendulum {
    /// `n` pendulums seeded with `seed`.
    pub fn new(n: usize, seed: u64) -> Pendulum {
        let mut p = Pendulum {
            reward_scale: 1.0,
            theta: vec![0.0; n],
            theta_dot: vec![0.0; n],
            t: vec![0; n],
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            returns: vec![0.0; n],
            finished: Vec::new(),
        };
        for i in 0..n {
            p.reset(i);
        }
        p
    }

    fn reset(&mut self, i: usize) {
        self.theta[i] = self
            .rng
            .random_range(-std::f32::consts::PI..std::f32::consts::PI);
        self.theta_dot[i] = self.rng.random_range(-1.0..1.0);
        self.t[i] = 0;
        self.returns[i] = 0.0;
    }

    /// Mean return of the episodes finished since the last call (NaN if none).
    pub fn take_mean_return(&mut self) -> f64 {
        let r = if self.finished.is_empty() {
            f64::NAN
        } else {
            self.finished.iter().sum::<f64>() / self.finished.len() as f64
        };
        self.finished.clear();
        r
    }

    fn write_obs(&self, obs: &mut [f32]) {
        for i in 0..self.theta.len() {
            obs[3 * i] = self.theta[i].cos();
            obs[3 * i + 1] = self.theta[i].sin();
            obs[3 * i + 2] = self.theta_dot[i];
        }
    }
}

#[allow(clippy::needless_range_loop)] // every per-env array is indexed alike
impl VecEnvironment for Pendulum {
    fn num_envs(&self) -> usize {
        self.theta.len()
    }

    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs_dim: 3,
            action_dim: 1,
            layout_hash: None,
        }
    }

    fn observe(&mut self, obs: &mut [f32]) -> Result<(), LearnError> {
        self.write_obs(obs);
        Ok(())
    }

    fn groups(&self, ids: &mut [u32]) {
        ids.fill(0);
    }

    fn wait_step(
        &mut self,
        actions: &[f32],
        out: EnvStepBuffers<'_>,
    ) -> Result<SegmentStep, LearnError> {
        for i in 0..self.theta.len() {
            let u = actions[i].clamp(-MAX_TORQUE, MAX_TORQUE);
            let th = self.theta[i];
            let thdot = self.theta_dot[i];
            let cost = angle_normalize(th).powi(2) + 0.1 * thdot * thdot + 0.001 * u * u;
            let new_thdot = (thdot + (3.0 * G / (2.0 * L) * th.sin() + 3.0 / (M * L * L) * u) * DT)
                .clamp(-MAX_SPEED, MAX_SPEED);
            self.theta[i] = th + new_thdot * DT;
            self.theta_dot[i] = new_thdot;
            self.t[i] += 1;
            out.reward[i] = -cost * self.reward_scale;
            out.terminated[i] = 0;
            self.returns[i] -= cost as f64;
            let timeout = self.t[i] >= EPISODE_STEPS;
            out.truncated[i] = timeout as u8;
            if timeout {
                self.finished.push(self.returns[i]);
                self.reset(i);
            }
        }
        self.write_obs(out.obs);
        Ok(SegmentStep::Stepped(0))
    }
}

impl Curricula for Pendulum {
    fn restart(&mut self, epoch: u64) -> Result<(), LearnError> {
        self.rng = ChaCha8Rng::seed_from_u64(self.seed ^ epoch.wrapping_mul(0x9e37_79b9_7f4a_7c15));
        for i in 0..self.theta.len() {
            self.reset(i);
        }
        Ok(())
    }

    fn save_episodes(
        &mut self,
        dir: &Path,
        stem: &str,
    ) -> Result<Option<SavedEpisodes>, LearnError> {
        let json = serde_json::to_vec(self).expect("pendulums serialise");
        let file = checkpoint::write_file_ref(dir, &format!("{stem}.pendulum"), &json)?;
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
                "episodes: {} files, the pendulums write one",
                saved.files.len()
            )));
        };
        let bytes = checkpoint::read_file_ref(dir, dir, file)?;
        let p: Pendulum = serde_json::from_slice(&bytes).map_err(|e| LearnError::Checkpoint {
            path: dir.join(&file.file),
            message: e.to_string(),
        })?;
        if p.theta.len() != self.theta.len() {
            return Err(LearnError::TrainState(format!(
                "episodes: {} pendulums saved, these are {}",
                p.theta.len(),
                self.theta.len()
            )));
        }
        *self = p;
        Ok((0..self.theta.len()).map(Some).collect())
    }

    fn state(&self) -> serde_json::Value {
        serde_json::Value::Null
    }

    fn load_state(&mut self, _state: &serde_json::Value) -> Result<(), LearnError> {
        Ok(())
    }

    fn metrics(&self) -> Vec<(String, f64)> {
        Vec::new()
    }

    fn score(&self) -> f64 {
        f64::NAN
    }
}
