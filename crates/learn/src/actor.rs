//! A policy as an actor: a batch of observations in, actions out, either
//! the policy mean or a sample from its Gaussian drawn with the actor's own
//! seeded noise stream. What scoring, recording and evaluation run a
//! checkpoint with; training samples in the runner, which keeps the noise
//! it drew for the update.

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{Device, Kind, Tensor};

use crate::policy::ActorCritic;

/// A policy acting: its mean, or seeded samples.
pub struct PolicyActor<'a> {
    net: &'a ActorCritic,
    /// The noise stream of sampled actions (`None`: the mean).
    noise: Option<ChaCha8Rng>,
}

impl<'a> PolicyActor<'a> {
    /// Acts with the policy mean.
    pub fn mean(net: &'a ActorCritic) -> PolicyActor<'a> {
        PolicyActor { net, noise: None }
    }

    /// Acts with samples, `noise` drawing one standard normal per action
    /// component, env by env.
    pub fn sampled(net: &'a ActorCritic, noise: ChaCha8Rng) -> PolicyActor<'a> {
        PolicyActor {
            net,
            noise: Some(noise),
        }
    }

    /// Whether it samples.
    pub fn is_sampled(&self) -> bool {
        self.noise.is_some()
    }

    /// Writes the actions for `obs` (`[k, obs_dim]`, row-major) into
    /// `actions` (`[k, action_dim]`).
    pub fn act(&mut self, obs: &[f32], actions: &mut [f32]) {
        let (d, a) = (self.net.obs_dim(), self.net.action_dim());
        let k = (obs.len() / d.max(1)) as i64;
        debug_assert_eq!(actions.len(), k as usize * a);
        let dev = self.net.device();
        let eps = self.noise.as_mut().map(|rng| {
            let z: Vec<f32> = (0..actions.len())
                .map(|_| StandardNormal.sample(rng))
                .collect();
            Tensor::from_slice(&z).view([k, a as i64]).to_device(dev)
        });
        tch::no_grad(|| {
            let x = Tensor::from_slice(obs).view([k, d as i64]).to_device(dev);
            let dist = self.net.infer(&x);
            let act = match &eps {
                Some(e) => &dist.mean + &dist.std * e,
                None => dist.mean,
            };
            act.to_device(Device::Cpu)
                .to_kind(Kind::Float)
                .contiguous()
                .copy_data(actions, actions.len());
        });
    }
}
