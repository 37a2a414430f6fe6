//! PPO's hyper-parameters (`[ppo]`).

use serde::{Deserialize, Serialize};

/// Learning-rate rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// rsl_rl's adaptive rule: ÷1.5 when KL > 2·target, ×1.5 when KL < target/2.
    #[default]
    Adaptive,
    /// Constant learning rate.
    Fixed,
}

/// PPO hyper-parameters; defaults are rsl_rl's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Rollout length per env per iteration.
    pub steps_per_env: usize,
    /// Passes over the rollout per update.
    pub epochs: usize,
    /// Minibatches per epoch.
    pub minibatches: usize,
    /// Surrogate and value clip ε.
    pub clip: f32,
    /// Discount γ.
    pub gamma: f32,
    /// GAE λ.
    pub lam: f32,
    /// Value-loss coefficient β.
    pub value_coef: f32,
    /// Clip the value loss around the rollout's values.
    pub clip_value: bool,
    /// Entropy bonus coefficient.
    pub entropy_coef: f32,
    /// Global gradient-norm clip.
    pub max_grad_norm: f32,
    /// Initial (or fixed) Adam learning rate.
    pub learning_rate: f64,
    /// Learning-rate rule.
    pub lr_schedule: LrSchedule,
    /// KL target of the adaptive rule.
    pub desired_kl: f64,
    /// The paper's `c` in `L_RL = L_surr − c·KL[π_old‖π] + β·L_value`, here
    /// added as a penalty `+c·KL` on the minimised loss (0 = rsl_rl).
    pub kl_coef: f32,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            steps_per_env: 24,
            epochs: 5,
            minibatches: 4,
            clip: 0.2,
            gamma: 0.99,
            lam: 0.95,
            value_coef: 1.0,
            clip_value: true,
            entropy_coef: 0.005,
            max_grad_norm: 1.0,
            learning_rate: 1e-3,
            lr_schedule: LrSchedule::Adaptive,
            desired_kl: 0.01,
            kl_coef: 0.0,
        }
    }
}
