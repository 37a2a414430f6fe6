//! Who labels a rollout for behaviour cloning: the parents' action mean
//! and std on the student's own states (DAgger). Two labellers exist: the
//! parents loaded in this process ([`InProcessParents`], `pedigree train`)
//! and the expert processes of a job's graph (the learner process's). Both
//! write through [`RolloutStorage::set_label`].

use tch::{Device, Kind, Tensor};

use crate::error::LearnError;
use crate::policy::ActorCritic;
use crate::storage::RolloutStorage;

/// Labels the samples of a rollout.
pub trait Labeller {
    /// Writes the parents' labels of `storage`'s samples routed to them.
    fn label(&mut self, storage: &mut RolloutStorage) -> Result<(), LearnError>;
}

/// A parent and the groups it labels.
pub struct Expert {
    /// The parent policy (with its own normaliser).
    pub policy: ActorCritic,
    /// Group ids whose samples it labels.
    pub groups: Vec<u32>,
    /// Its weights' sha256 (provenance of the child).
    pub weights_sha256: String,
}

/// The parents, loaded in this process.
pub struct InProcessParents {
    /// Each parent and its groups (none for a specialist).
    pub experts: Vec<Expert>,
}

impl Labeller for InProcessParents {
    fn label(&mut self, storage: &mut RolloutStorage) -> Result<(), LearnError> {
        let (d, a) = (storage.obs_dim, storage.action_dim);
        for e in &self.experts {
            let idx: Vec<usize> = (0..storage.len())
                .filter(|&i| e.groups.contains(&storage.groups[i]))
                .collect();
            if idx.is_empty() {
                continue;
            }
            let mut raw = Vec::with_capacity(idx.len() * d);
            for &i in &idx {
                raw.extend_from_slice(&storage.raw_obs[i * d..(i + 1) * d]);
            }
            let dev = e.policy.device();
            let x = Tensor::from_slice(&raw)
                .view([idx.len() as i64, d as i64])
                .to_device(dev);
            let label = e.policy.infer(&x);
            let mut mu = vec![0.0f32; idx.len() * a];
            let mut sigma = vec![0.0f32; idx.len() * a];
            to_vec(&label.mean, &mut mu);
            to_vec(&label.std, &mut sigma);
            for (k, &i) in idx.iter().enumerate() {
                let span = k * a..(k + 1) * a;
                storage.set_label(i, &mu[span.clone()], &sigma[span]);
            }
        }
        Ok(())
    }
}

/// Copies a tensor's values (on any device) into `out`.
pub(crate) fn to_vec(t: &Tensor, out: &mut [f32]) {
    t.to_device(Device::Cpu)
        .to_kind(Kind::Float)
        .contiguous()
        .copy_data(out, out.len());
}
