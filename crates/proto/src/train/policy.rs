//! The actor-critic's architecture (`[policy]`).

use serde::{Deserialize, Serialize};

/// Hidden-layer non-linearity of the actor and critic MLPs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// ELU (rsl_rl's default for legged robots).
    #[default]
    Elu,
    /// ReLU.
    Relu,
    /// tanh.
    Tanh,
}

/// How the learnable state-independent std is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StdParam {
    /// σ itself is the parameter (rsl_rl's `scalar`); clamped to stay positive.
    #[default]
    Scalar,
    /// log σ is the parameter.
    Log,
}

/// Actor-critic architecture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// Actor hidden sizes.
    pub actor_hidden: Vec<usize>,
    /// Critic hidden sizes (a separate network).
    pub critic_hidden: Vec<usize>,
    /// Hidden non-linearity.
    pub activation: Activation,
    /// Initial σ of every action dimension.
    pub init_std: f32,
    /// Parameterisation of the state-independent σ.
    pub std_param: StdParam,
    /// σ from a linear head on the actor's last hidden layer (log σ,
    /// clamped) instead of a state-independent parameter.
    pub state_dependent_std: bool,
    /// Normalise observations by their running mean and std (the statistics
    /// are kept and saved either way).
    pub normalize_obs: bool,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            actor_hidden: vec![256, 128, 64],
            critic_hidden: vec![256, 128, 64],
            activation: Activation::Elu,
            init_std: 1.0,
            std_param: StdParam::Scalar,
            state_dependent_std: false,
            normalize_obs: true,
        }
    }
}
