//! The actor-critic: an MLP actor giving the mean of a diagonal Gaussian,
//! a learnable σ (state-independent, or a state-dependent head), a separate
//! MLP critic, and the empirical observation normaliser, all in one
//! `VarStore` so that one safetensors file holds the whole policy.

use pedigree_proto::{Activation, PolicyConfig, StdParam};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

/// Added to the normaliser's std, as rsl_rl does, so constant inputs stay finite.
const NORM_EPS: f64 = 1e-2;
/// Normalised observations are clipped to ±this: a feature that barely
/// varies (the height scan on flat ground) would otherwise reach tens of σ
/// when the pup falls.
const NORM_CLIP: f64 = 5.0;
/// σ never goes below this, whatever the optimiser does to the parameter.
const MIN_STD: f64 = 1e-3;
/// Clamp of the state-dependent head's log σ.
const LOG_STD_RANGE: (f64, f64) = (-7.0, 2.0);

/// A batch of policy outputs.
pub struct Dist {
    /// Action mean μ, `[B, A]`.
    pub mean: Tensor,
    /// Action std σ, `[B, A]` (broadcast when state-independent).
    pub std: Tensor,
}

impl Dist {
    /// Sum over action dims of the Gaussian log-density of `actions`, `[B]`.
    pub fn log_prob(&self, actions: &Tensor) -> Tensor {
        let z = (actions - &self.mean) / &self.std;
        (z.square() * -0.5 - self.std.log() - 0.5 * (2.0 * std::f64::consts::PI).ln())
            .sum_dim_intlist(-1, false, Kind::Float)
    }

    /// Sum over action dims of the entropy, `[B]`.
    pub fn entropy(&self) -> Tensor {
        (self.std.log() + 0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(
            -1,
            false,
            Kind::Float,
        )
    }

    /// `KL[old ‖ self]` per sample, `[B]`.
    pub fn kl_from(&self, old_mean: &Tensor, old_std: &Tensor) -> Tensor {
        ((&self.std / old_std).log()
            + (old_std.square() + (old_mean - &self.mean).square()) / (self.std.square() * 2.0)
            - 0.5)
            .sum_dim_intlist(-1, false, Kind::Float)
    }
}

/// Running mean and variance of the observations (rsl_rl's
/// `EmpiricalNormalization`), stored as non-trainable variables.
pub struct ObsNormalizer {
    mean: Tensor,
    var: Tensor,
    count: Tensor,
}

impl ObsNormalizer {
    fn new(p: nn::Path, dim: i64) -> ObsNormalizer {
        ObsNormalizer {
            mean: p.zeros_no_train("mean", &[dim]),
            var: p.ones_no_train("var", &[dim]),
            count: p.zeros_no_train("count", &[1]),
        }
    }

    /// Merges the statistics of a batch `[B, D]` (Chan et al.'s parallel update).
    pub fn update(&mut self, x: &Tensor) {
        tch::no_grad(|| {
            let b = x.size()[0] as f64;
            let count = self.count.double_value(&[0]);
            let rate = b / (count + b);
            let mean_x = x.mean_dim(0, false, Kind::Float);
            let var_x = x.var_dim(0, false, false);
            let delta = &mean_x - &self.mean;
            let new_mean = &self.mean + &delta * rate;
            let new_var = &self.var + (var_x - &self.var + &delta * (&mean_x - &new_mean)) * rate;
            self.mean.copy_(&new_mean);
            self.var.copy_(&new_var);
            let _ = self.count.fill_(count + b);
        });
    }

    /// `clip((x − mean) / (std + ε), ±5)`.
    pub fn normalize(&self, x: &Tensor) -> Tensor {
        ((x - &self.mean) / (self.var.sqrt() + NORM_EPS)).clamp(-NORM_CLIP, NORM_CLIP)
    }

    /// Observations merged so far.
    pub fn count(&self) -> f64 {
        self.count.double_value(&[0])
    }
}

/// The student (or a loaded parent): actor, σ, critic and normaliser.
pub struct ActorCritic {
    /// Every variable, trainable or not; saved as one safetensors file.
    pub vs: nn::VarStore,
    actor: Vec<nn::Linear>,
    critic: Vec<nn::Linear>,
    std_param: Option<Tensor>,
    std_head: Option<nn::Linear>,
    normalizer: ObsNormalizer,
    cfg: PolicyConfig,
    obs_dim: usize,
    action_dim: usize,
}

fn mlp(p: nn::Path, input: i64, hidden: &[usize], output: Option<i64>) -> Vec<nn::Linear> {
    let mut layers = Vec::new();
    let mut width = input;
    for (i, &h) in hidden.iter().enumerate() {
        layers.push(nn::linear(&p / i, width, h as i64, Default::default()));
        width = h as i64;
    }
    if let Some(out) = output {
        layers.push(nn::linear(
            &p / hidden.len(),
            width,
            out,
            Default::default(),
        ));
    }
    layers
}

impl ActorCritic {
    /// A freshly initialised policy (PyTorch's default Linear init; seed it
    /// with `tch::manual_seed` first for a reproducible start).
    pub fn new(cfg: &PolicyConfig, obs_dim: usize, action_dim: usize, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let (o, a) = (obs_dim as i64, action_dim as i64);
        let actor = mlp(&root / "actor", o, &cfg.actor_hidden, Some(a));
        let critic = mlp(&root / "critic", o, &cfg.critic_hidden, Some(1));
        let (std_param, std_head) = if cfg.state_dependent_std {
            let last = *cfg.actor_hidden.last().expect("validated: hidden layers") as i64;
            let head = nn::linear(
                &root / "std_head",
                last,
                a,
                nn::LinearConfig {
                    ws_init: nn::Init::Const(0.0),
                    bs_init: Some(nn::Init::Const((cfg.init_std as f64).ln())),
                    bias: true,
                },
            );
            (None, Some(head))
        } else {
            let init = match cfg.std_param {
                StdParam::Scalar => cfg.init_std as f64,
                StdParam::Log => (cfg.init_std as f64).ln(),
            };
            (Some(root.var("std", &[a], nn::Init::Const(init))), None)
        };
        let normalizer = ObsNormalizer::new(&root / "normalizer", o);
        ActorCritic {
            vs,
            actor,
            critic,
            std_param,
            std_head,
            normalizer,
            cfg: cfg.clone(),
            obs_dim,
            action_dim,
        }
    }

    /// The architecture it was built with.
    pub fn config(&self) -> &PolicyConfig {
        &self.cfg
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action size.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// The device its variables live on.
    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// The observation normaliser.
    pub fn normalizer(&self) -> &ObsNormalizer {
        &self.normalizer
    }

    /// Folds a raw batch `[B, D]` into the normaliser (training only).
    pub fn update_normalizer(&mut self, raw_obs: &Tensor) {
        self.normalizer.update(raw_obs);
    }

    /// Normalises a raw batch with the current statistics (the identity
    /// when the architecture turns normalisation off).
    pub fn normalize(&self, raw_obs: &Tensor) -> Tensor {
        if self.cfg.normalize_obs {
            self.normalizer.normalize(raw_obs)
        } else {
            raw_obs.shallow_clone()
        }
    }

    fn activate(&self, x: Tensor) -> Tensor {
        match self.cfg.activation {
            Activation::Elu => x.elu(),
            Activation::Relu => x.relu(),
            Activation::Tanh => x.tanh(),
        }
    }

    /// Actor distribution on *normalised* observations.
    pub fn dist(&self, obs: &Tensor) -> Dist {
        let mut x = obs.shallow_clone();
        let last = self.actor.len() - 1;
        for layer in &self.actor[..last] {
            x = self.activate(layer.forward(&x));
        }
        let mean = self.actor[last].forward(&x);
        let std = match (&self.std_param, &self.std_head) {
            (_, Some(head)) => head
                .forward(&x)
                .clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1)
                .exp(),
            (Some(p), None) => {
                let s = match self.cfg.std_param {
                    StdParam::Scalar => p.clamp_min(MIN_STD),
                    StdParam::Log => p.exp().clamp_min(MIN_STD),
                };
                s.expand_as(&mean)
            }
            (None, None) => unreachable!("one σ parameterisation is always built"),
        };
        Dist { mean, std }
    }

    /// Critic value on *normalised* observations, `[B]`.
    pub fn value(&self, obs: &Tensor) -> Tensor {
        let mut x = obs.shallow_clone();
        let last = self.critic.len() - 1;
        for layer in &self.critic[..last] {
            x = self.activate(layer.forward(&x));
        }
        self.critic[last].forward(&x).squeeze_dim(-1)
    }

    /// The distribution on raw observations (normalised here), without
    /// gradients: what a policy acts with and what a parent serves as its
    /// labels μ_E, σ_E.
    pub fn infer(&self, raw_obs: &Tensor) -> Dist {
        tch::no_grad(|| self.dist(&self.normalize(raw_obs)))
    }

    /// Trainable parameters, sorted by name (a stable order for the optimiser
    /// state in checkpoints).
    pub fn trainable(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self
            .vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Number of trainable scalars.
    pub fn num_parameters(&self) -> i64 {
        self.trainable().iter().map(|(_, t)| t.numel() as i64).sum()
    }
}
