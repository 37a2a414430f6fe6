//! Rollout storage `[T, N, …]` in plain `f32` slices (time-major, env-minor),
//! holding beside the PPO fields the parents' labels μ_E, σ_E and a
//! per-sample label mask, and GAE with timeout bootstrapping.

/// One iteration's rollout of `T` steps of `N` envs.
#[derive(Debug, Clone)]
pub struct RolloutStorage {
    /// Steps per env `T`.
    pub steps: usize,
    /// Envs `N`.
    pub envs: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub action_dim: usize,
    /// Normalised observations the student acted on, `[T, N, D]`.
    pub obs: Vec<f32>,
    /// Raw observations (kept for relabelling by the parents), `[T, N, D]`.
    pub raw_obs: Vec<f32>,
    /// Sampled actions, `[T, N, A]`.
    pub actions: Vec<f32>,
    /// Rewards after timeout bootstrapping, `[T, N]`.
    pub rewards: Vec<f32>,
    /// 1 where the episode ended (terminated or truncated) at this step.
    pub dones: Vec<f32>,
    /// Critic values `V(s_t)`, `[T, N]`.
    pub values: Vec<f32>,
    /// `log π_old(a_t | s_t)`, `[T, N]`.
    pub log_probs: Vec<f32>,
    /// The rollout policy's μ, `[T, N, A]`.
    pub mu: Vec<f32>,
    /// The rollout policy's σ, `[T, N, A]`.
    pub sigma: Vec<f32>,
    /// Parent's μ_E, `[T, N, A]` (0 where unlabelled).
    pub expert_mu: Vec<f32>,
    /// Parent's σ_E, `[T, N, A]` (0 where unlabelled).
    pub expert_sigma: Vec<f32>,
    /// 1 where a parent labelled the sample, `[T, N]`.
    pub label_mask: Vec<f32>,
    /// Terrain (group) id of each sample, `[T, N]`: routes relabelling.
    pub groups: Vec<u32>,
    /// GAE returns, `[T, N]` (after [`RolloutStorage::compute_returns`]).
    pub returns: Vec<f32>,
    /// GAE advantages, `[T, N]` (after [`RolloutStorage::compute_returns`]).
    pub advantages: Vec<f32>,
    filled: usize,
}

/// What the runner records for one step of all `N` envs.
pub struct StepRecord<'a> {
    /// Normalised observations, `[N, D]`.
    pub obs: &'a [f32],
    /// Raw observations, `[N, D]`.
    pub raw_obs: &'a [f32],
    /// Actions, `[N, A]`.
    pub actions: &'a [f32],
    /// Rewards as the env gave them, `[N]`.
    pub rewards: &'a [f32],
    /// Terminated flags, `[N]`.
    pub terminated: &'a [u8],
    /// Truncated (time-out) flags, `[N]`.
    pub truncated: &'a [u8],
    /// `V(s_t)`, `[N]`.
    pub values: &'a [f32],
    /// Log-probabilities, `[N]`.
    pub log_probs: &'a [f32],
    /// μ, `[N, A]`.
    pub mu: &'a [f32],
    /// σ, `[N, A]`.
    pub sigma: &'a [f32],
    /// Group ids, `[N]`.
    pub groups: &'a [u32],
}

impl RolloutStorage {
    /// Empty storage for `steps × envs` samples.
    pub fn new(steps: usize, envs: usize, obs_dim: usize, action_dim: usize) -> Self {
        let (s, so, sa) = (
            steps * envs,
            steps * envs * obs_dim,
            steps * envs * action_dim,
        );
        RolloutStorage {
            steps,
            envs,
            obs_dim,
            action_dim,
            obs: vec![0.0; so],
            raw_obs: vec![0.0; so],
            actions: vec![0.0; sa],
            rewards: vec![0.0; s],
            dones: vec![0.0; s],
            values: vec![0.0; s],
            log_probs: vec![0.0; s],
            mu: vec![0.0; sa],
            sigma: vec![0.0; sa],
            expert_mu: vec![0.0; sa],
            expert_sigma: vec![0.0; sa],
            label_mask: vec![0.0; s],
            groups: vec![0; s],
            returns: vec![0.0; s],
            advantages: vec![0.0; s],
            filled: 0,
        }
    }

    /// Stores a parent's label of `sample` (`t * envs + env`): μ_E and
    /// σ_E (`action_dim` each), and marks it labelled. The one place labels
    /// enter the rollout, whether the parents run in process or as expert
    /// processes.
    pub fn set_label(&mut self, sample: usize, mu: &[f32], sigma: &[f32]) {
        let a = self.action_dim;
        self.expert_mu[sample * a..(sample + 1) * a].copy_from_slice(mu);
        self.expert_sigma[sample * a..(sample + 1) * a].copy_from_slice(sigma);
        self.label_mask[sample] = 1.0;
    }

    /// Samples `T·N`.
    pub fn len(&self) -> usize {
        self.steps * self.envs
    }

    /// Whether it holds no samples at all (`T·N = 0`).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Steps recorded since the last [`RolloutStorage::clear`].
    pub fn filled(&self) -> usize {
        self.filled
    }

    /// Starts a new rollout.
    pub fn clear(&mut self) {
        self.filled = 0;
        self.label_mask.fill(0.0);
        self.expert_mu.fill(0.0);
        self.expert_sigma.fill(0.0);
    }

    /// Records one step of all envs at the next free step. On a time-out
    /// the reward is bootstrapped, `r += γ·V(s_t)` (rsl_rl's approximation
    /// of the cut-off tail), and the step counts as an episode end for GAE.
    pub fn push(&mut self, step: &StepRecord<'_>, gamma: f32) {
        assert!(self.filled < self.steps, "rollout storage is full");
        self.push_rows(self.filled, 0, step, gamma);
        self.filled += 1;
    }

    /// Records step `t` of the envs `first..first + k` (`k` = the record's
    /// length), as [`RolloutStorage::push`] does for all of them: segments
    /// (one sim actor's batch each) arrive apart. Call
    /// [`RolloutStorage::mark_filled`] once every segment holds `T` steps.
    pub fn push_rows(&mut self, t: usize, first: usize, step: &StepRecord<'_>, gamma: f32) {
        let (n, d, a) = (self.envs, self.obs_dim, self.action_dim);
        let k = step.values.len();
        assert!(
            t < self.steps && first + k <= n,
            "step {t} rows {first}+{k} outside the storage"
        );
        let base = t * n + first;
        let (s, so, sa) = (
            base..base + k,
            base * d..(base + k) * d,
            base * a..(base + k) * a,
        );
        self.obs[so.clone()].copy_from_slice(step.obs);
        self.raw_obs[so].copy_from_slice(step.raw_obs);
        self.actions[sa.clone()].copy_from_slice(step.actions);
        self.mu[sa.clone()].copy_from_slice(step.mu);
        self.sigma[sa].copy_from_slice(step.sigma);
        self.values[s.clone()].copy_from_slice(step.values);
        self.log_probs[s.clone()].copy_from_slice(step.log_probs);
        self.groups[s.clone()].copy_from_slice(step.groups);
        for (k, i) in s.enumerate() {
            let timeout = step.truncated[k] != 0;
            self.rewards[i] = step.rewards[k] + if timeout { gamma * step.values[k] } else { 0.0 };
            self.dones[i] = (timeout || step.terminated[k] != 0) as u8 as f32;
        }
    }

    /// Declares the rollout complete after segment-wise
    /// [`RolloutStorage::push_rows`].
    pub fn mark_filled(&mut self) {
        self.filled = self.steps;
    }

    /// A copy holding only the envs whose `keep` flag is set (in order):
    /// the rollout of a sim actor that vanished mid-iteration is dropped.
    pub fn retain_envs(&self, keep: &[bool]) -> RolloutStorage {
        assert_eq!(keep.len(), self.envs);
        let kept: Vec<usize> = (0..self.envs).filter(|&e| keep[e]).collect();
        let mut out = RolloutStorage::new(self.steps, kept.len(), self.obs_dim, self.action_dim);
        out.filled = self.filled;
        let (n, m) = (self.envs, kept.len());
        fn rows<T: Copy>(src: &[T], dst: &mut [T], n: usize, m: usize, w: usize, kept: &[usize]) {
            let steps = src.len() / (n * w).max(1);
            for t in 0..steps {
                for (j, &e) in kept.iter().enumerate() {
                    let (si, di) = ((t * n + e) * w, (t * m + j) * w);
                    dst[di..di + w].copy_from_slice(&src[si..si + w]);
                }
            }
        }
        let (d, a) = (self.obs_dim, self.action_dim);
        rows(&self.obs, &mut out.obs, n, m, d, &kept);
        rows(&self.raw_obs, &mut out.raw_obs, n, m, d, &kept);
        rows(&self.actions, &mut out.actions, n, m, a, &kept);
        rows(&self.mu, &mut out.mu, n, m, a, &kept);
        rows(&self.sigma, &mut out.sigma, n, m, a, &kept);
        rows(&self.expert_mu, &mut out.expert_mu, n, m, a, &kept);
        rows(&self.expert_sigma, &mut out.expert_sigma, n, m, a, &kept);
        rows(&self.rewards, &mut out.rewards, n, m, 1, &kept);
        rows(&self.dones, &mut out.dones, n, m, 1, &kept);
        rows(&self.values, &mut out.values, n, m, 1, &kept);
        rows(&self.log_probs, &mut out.log_probs, n, m, 1, &kept);
        rows(&self.label_mask, &mut out.label_mask, n, m, 1, &kept);
        rows(&self.groups, &mut out.groups, n, m, 1, &kept);
        rows(&self.returns, &mut out.returns, n, m, 1, &kept);
        rows(&self.advantages, &mut out.advantages, n, m, 1, &kept);
        out
    }

    /// GAE(γ, λ) from `last_values = V(s_T)`; fills `returns` and
    /// `advantages` (raw; the update normalises them).
    pub fn compute_returns(&mut self, last_values: &[f32], gamma: f32, lam: f32) {
        assert_eq!(self.filled, self.steps, "rollout is not complete");
        gae(
            &self.rewards,
            &self.values,
            &self.dones,
            last_values,
            gamma,
            lam,
            &mut self.advantages,
            &mut self.returns,
        );
    }
}

/// Generalised advantage estimation over `[T, N]` slices:
/// `δ_t = r_t + γ·V_{t+1}·(1 − done_t) − V_t`,
/// `A_t = δ_t + γλ·(1 − done_t)·A_{t+1}`, `R_t = A_t + V_t`.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[f32],
    last_values: &[f32],
    gamma: f32,
    lam: f32,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let n = last_values.len();
    let steps = rewards.len() / n;
    let mut running = vec![0.0f32; n];
    for t in (0..steps).rev() {
        for e in 0..n {
            let i = t * n + e;
            let next_value = if t + 1 == steps {
                last_values[e]
            } else {
                values[i + n]
            };
            let not_done = 1.0 - dones[i];
            let delta = rewards[i] + gamma * next_value * not_done - values[i];
            running[e] = delta + gamma * lam * not_done * running[e];
            advantages[i] = running[e];
            returns[i] = running[e] + values[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_a_hand_computation() {
        // One env, three steps, the episode ends after step 1.
        let (g, l) = (0.9f32, 0.5f32);
        let r = [1.0, 2.0, 3.0];
        let v = [0.5, 1.0, 1.5];
        let d = [0.0, 1.0, 0.0];
        let last = [2.0];
        let mut a = [0.0; 3];
        let mut ret = [0.0; 3];
        gae(&r, &v, &d, &last, g, l, &mut a, &mut ret);
        let d2 = 3.0 + g * 2.0 - 1.5; // t = 2 bootstraps from V(s_3)
        let d1 = 2.0 - 1.0; // t = 1 ends the episode
        let d0 = 1.0 + g * 1.0 - 0.5;
        let a2 = d2;
        let a1 = d1;
        let a0 = d0 + g * l * a1;
        for (got, want) in a.iter().zip([a0, a1, a2]) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
        for (i, want) in [a0 + 0.5, a1 + 1.0, a2 + 1.5].iter().enumerate() {
            assert!((ret[i] - want).abs() < 1e-6);
        }
    }

    #[test]
    fn timeout_bootstraps_the_reward_and_ends_the_episode() {
        let mut s = RolloutStorage::new(1, 2, 1, 1);
        let z = [0.0f32; 2];
        s.push(
            &StepRecord {
                obs: &z,
                raw_obs: &z,
                actions: &z,
                rewards: &[1.0, 1.0],
                terminated: &[0, 1],
                truncated: &[1, 0],
                values: &[4.0, 4.0],
                log_probs: &z,
                mu: &z,
                sigma: &z,
                groups: &[0, 0],
            },
            0.5,
        );
        assert_eq!(s.rewards, [3.0, 1.0]);
        assert_eq!(s.dones, [1.0, 1.0]);
    }

    #[test]
    fn segments_fill_their_rows_and_retain_drops_envs() {
        let mut s = RolloutStorage::new(2, 3, 1, 1);
        let rec = |v: f32, k: usize| (vec![v; k], vec![0u8; k], vec![7u32; k]);
        for t in 0..2 {
            // Env 0..2 is one segment, env 2 another.
            for (first, k) in [(0, 2), (2, 1)] {
                let v = (10 * t + first) as f32;
                let (x, flags, g) = rec(v, k);
                s.push_rows(
                    t,
                    first,
                    &StepRecord {
                        obs: &x,
                        raw_obs: &x,
                        actions: &x,
                        rewards: &x,
                        terminated: &flags,
                        truncated: &flags,
                        values: &x,
                        log_probs: &x,
                        mu: &x,
                        sigma: &x,
                        groups: &g,
                    },
                    0.9,
                );
            }
        }
        s.mark_filled();
        assert_eq!(s.values, [0.0, 0.0, 2.0, 10.0, 10.0, 12.0]);
        let kept = s.retain_envs(&[true, false, true]);
        assert_eq!((kept.envs, kept.filled()), (2, 2));
        assert_eq!(kept.values, [0.0, 2.0, 10.0, 12.0]);
        assert_eq!(kept.obs, [0.0, 2.0, 10.0, 12.0]);
    }
}
