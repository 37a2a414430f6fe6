//! The combined loss `L = w·L_BC + (1 − w)·L_RL` and the update that applies
//! it: PPO as rsl_rl does it (clipped surrogate, clipped value loss, entropy
//! bonus, adaptive learning rate toward a KL target, gradient-norm clip) plus
//! behaviour cloning of the parents' μ_E and σ_E on the labelled samples.
//!
//! The paper writes `L_RL = L_surr − c·KL[π_old‖π] + β·L_value` as an
//! objective; here everything is a loss to minimise, so the KL enters as the
//! penalty `+c·KL`. With `c = 0` (the default) this is rsl_rl's PPO, where
//! the KL is only *measured* and steers the adaptive learning rate (÷1.5 when
//! KL > 2·target, ×1.5 when KL < target/2): the schedule keeps the policy
//! near π_old by shrinking steps, the `c` term by pulling the gradient; both
//! can be on at once.

use pedigree_proto::{LrSchedule, PpoConfig};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::policy::ActorCritic;
use crate::storage::RolloutStorage;

/// One minibatch as tensors (`M` samples).
pub struct Minibatch {
    /// Normalised observations `[M, D]`.
    pub obs: Tensor,
    /// Actions `[M, A]`.
    pub actions: Tensor,
    /// `log π_old(a|s)` `[M]`.
    pub old_log_probs: Tensor,
    /// π_old's μ `[M, A]`.
    pub old_mu: Tensor,
    /// π_old's σ `[M, A]`.
    pub old_sigma: Tensor,
    /// Rollout values `[M]`.
    pub old_values: Tensor,
    /// GAE returns `[M]`.
    pub returns: Tensor,
    /// Normalised advantages `[M]`.
    pub advantages: Tensor,
    /// Parents' μ_E `[M, A]`.
    pub expert_mu: Tensor,
    /// Parents' σ_E `[M, A]`.
    pub expert_sigma: Tensor,
    /// 1 for labelled samples `[M]`.
    pub label_mask: Tensor,
}

/// The loss terms of one minibatch (scalar tensors, with gradients).
pub struct LossTerms {
    /// Clipped surrogate `mean(max(−A·ρ, −A·clip(ρ, 1±ε)))`.
    pub surrogate: Tensor,
    /// (Clipped) value loss `mean(max((V−R)², (V_clip−R)²))`.
    pub value: Tensor,
    /// Mean entropy.
    pub entropy: Tensor,
    /// `mean KL[π_old ‖ π]`.
    pub kl: Tensor,
    /// `L_BC^μ`: mean over labelled samples of `‖μ − μ_E‖²` (0 if none).
    pub bc_mu: Tensor,
    /// `L_BC^σ`: mean over labelled samples of `‖σ − σ_E‖²` (0 if none).
    pub bc_sigma: Tensor,
}

impl LossTerms {
    /// `L_RL = L_surr + c·KL + β·L_value − entropy_coef·H`.
    pub fn rl(&self, cfg: &PpoConfig) -> Tensor {
        &self.surrogate + &self.kl * cfg.kl_coef as f64 + &self.value * cfg.value_coef as f64
            - &self.entropy * cfg.entropy_coef as f64
    }

    /// `L_BC = L_BC^μ + L_BC^σ`.
    pub fn bc(&self) -> Tensor {
        &self.bc_mu + &self.bc_sigma
    }

    /// `L = w·L_BC + (1 − w)·L_RL`.
    pub fn total(&self, cfg: &PpoConfig, w: f64) -> Tensor {
        self.bc() * w + self.rl(cfg) * (1.0 - w)
    }
}

/// Computes every loss term of `mb` under the current `policy`.
pub fn loss_terms(policy: &ActorCritic, mb: &Minibatch, cfg: &PpoConfig) -> LossTerms {
    let dist = policy.dist(&mb.obs);
    let values = policy.value(&mb.obs);
    let log_probs = dist.log_prob(&mb.actions);
    let eps = cfg.clip as f64;

    let ratio = (log_probs - &mb.old_log_probs).exp();
    let surr = -&mb.advantages * &ratio;
    let surr_clipped = -&mb.advantages * ratio.clamp(1.0 - eps, 1.0 + eps);
    let surrogate = surr.maximum(&surr_clipped).mean(Kind::Float);

    let value = if cfg.clip_value {
        let clipped = &mb.old_values + (&values - &mb.old_values).clamp(-eps, eps);
        (&values - &mb.returns)
            .square()
            .maximum(&(clipped - &mb.returns).square())
            .mean(Kind::Float)
    } else {
        (&values - &mb.returns).square().mean(Kind::Float)
    };
    let entropy = dist.entropy().mean(Kind::Float);
    let kl = dist.kl_from(&mb.old_mu, &mb.old_sigma).mean(Kind::Float);

    let labelled = mb.label_mask.sum(Kind::Float).clamp_min(1.0);
    let per_sample = |a: &Tensor, b: &Tensor| {
        ((a - b).square().sum_dim_intlist(-1, false, Kind::Float) * &mb.label_mask).sum(Kind::Float)
            / &labelled
    };
    let bc_mu = per_sample(&dist.mean, &mb.expert_mu);
    let bc_sigma = per_sample(&dist.std, &mb.expert_sigma);
    LossTerms {
        surrogate,
        value,
        entropy,
        kl,
        bc_mu,
        bc_sigma,
    }
}

/// Means over the minibatches of one update, plus the schedule state.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct UpdateStats {
    /// `w_i` used.
    pub bc_weight: f64,
    /// `L_BC^μ`.
    pub bc_mu: f64,
    /// `L_BC^σ`.
    pub bc_sigma: f64,
    /// Clipped surrogate.
    pub surrogate: f64,
    /// Value loss.
    pub value: f64,
    /// Mean entropy of the policy over the update's samples.
    pub entropy: f64,
    /// KL[π_old ‖ π].
    pub kl: f64,
    /// Learning rate after the update.
    pub learning_rate: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Mean σ of the policy.
    pub mean_std: f64,
    /// Fraction of samples labelled by a parent.
    pub labelled: f64,
}

/// PPO with parental BC (rsl_rl's `PPO`): the student, its optimiser and
/// the learning-rate state. Not the learner *process* (`pedigree learn`,
/// `pedigree_actors::learner`), which runs one of these.
pub struct Ppo {
    /// The policy being trained.
    pub policy: ActorCritic,
    /// Its optimiser.
    pub adam: Adam,
    /// Hyper-parameters.
    pub cfg: PpoConfig,
    /// Current learning rate.
    pub learning_rate: f64,
}

fn tensor(data: &[f32], shape: &[i64], device: Device) -> Tensor {
    Tensor::from_slice(data).view(shape).to_device(device)
}

impl Ppo {
    /// PPO for `policy`.
    pub fn new(policy: ActorCritic, cfg: PpoConfig) -> Ppo {
        let adam = Adam::new(policy.trainable());
        Ppo {
            learning_rate: cfg.learning_rate,
            policy,
            adam,
            cfg,
        }
    }

    /// Runs `epochs × minibatches` steps of the combined loss with BC weight
    /// `w` on a complete rollout (returns already computed). Minibatches are
    /// drawn from `rng`, so the update is reproducible.
    pub fn update(
        &mut self,
        storage: &RolloutStorage,
        w: f64,
        rng: &mut ChaCha8Rng,
    ) -> UpdateStats {
        let dev = self.policy.device();
        let (s, d, a) = (
            storage.len() as i64,
            storage.obs_dim as i64,
            storage.action_dim as i64,
        );
        let obs = tensor(&storage.obs, &[s, d], dev);
        let actions = tensor(&storage.actions, &[s, a], dev);
        let old_log_probs = tensor(&storage.log_probs, &[s], dev);
        let old_mu = tensor(&storage.mu, &[s, a], dev);
        let old_sigma = tensor(&storage.sigma, &[s, a], dev);
        let old_values = tensor(&storage.values, &[s], dev);
        let returns = tensor(&storage.returns, &[s], dev);
        let adv = tensor(&storage.advantages, &[s], dev);
        // Batch-level advantage normalisation, as rsl_rl.
        let advantages = (&adv - adv.mean(Kind::Float)) / (adv.std(true) + 1e-8);
        let expert_mu = tensor(&storage.expert_mu, &[s, a], dev);
        let expert_sigma = tensor(&storage.expert_sigma, &[s, a], dev);
        let label_mask = tensor(&storage.label_mask, &[s], dev);

        let mb_size = storage.len() / self.cfg.minibatches;
        let mut order: Vec<i64> = (0..s).collect();
        let mut sums = UpdateStats::default();
        let mut count = 0.0;
        for _ in 0..self.cfg.epochs {
            order.shuffle(rng);
            for chunk in order.chunks_exact(mb_size.max(1)) {
                let idx = Tensor::from_slice(chunk).to_device(dev);
                let pick = |t: &Tensor| t.index_select(0, &idx);
                let mb = Minibatch {
                    obs: pick(&obs),
                    actions: pick(&actions),
                    old_log_probs: pick(&old_log_probs),
                    old_mu: pick(&old_mu),
                    old_sigma: pick(&old_sigma),
                    old_values: pick(&old_values),
                    returns: pick(&returns),
                    advantages: pick(&advantages),
                    expert_mu: pick(&expert_mu),
                    expert_sigma: pick(&expert_sigma),
                    label_mask: pick(&label_mask),
                };
                let terms = loss_terms(&self.policy, &mb, &self.cfg);
                let kl = terms.kl.double_value(&[]);
                if self.cfg.lr_schedule == LrSchedule::Adaptive {
                    if kl > 2.0 * self.cfg.desired_kl {
                        self.learning_rate = (self.learning_rate / 1.5).max(1e-5);
                    } else if kl < 0.5 * self.cfg.desired_kl && kl > 0.0 {
                        self.learning_rate = (self.learning_rate * 1.5).min(1e-2);
                    }
                }
                let loss = terms.total(&self.cfg, w);
                let step = self.adam.backward_step(
                    &loss,
                    self.learning_rate,
                    self.cfg.max_grad_norm as f64,
                );
                sums.bc_mu += terms.bc_mu.double_value(&[]);
                sums.bc_sigma += terms.bc_sigma.double_value(&[]);
                sums.surrogate += terms.surrogate.double_value(&[]);
                sums.value += terms.value.double_value(&[]);
                sums.entropy += terms.entropy.double_value(&[]);
                sums.kl += kl;
                sums.grad_norm += step.grad_norm;
                count += 1.0;
            }
        }
        let mean_std = tch::no_grad(|| {
            self.policy
                .dist(&obs.narrow(0, 0, 1))
                .std
                .mean(Kind::Float)
                .double_value(&[])
        });
        UpdateStats {
            bc_weight: w,
            bc_mu: sums.bc_mu / count,
            bc_sigma: sums.bc_sigma / count,
            surrogate: sums.surrogate / count,
            value: sums.value / count,
            entropy: sums.entropy / count,
            kl: sums.kl / count,
            learning_rate: self.learning_rate,
            grad_norm: sums.grad_norm / count,
            mean_std,
            labelled: storage.label_mask.iter().map(|&m| m as f64).sum::<f64>()
                / storage.len().max(1) as f64,
        }
    }
}
