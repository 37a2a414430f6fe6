//! pedigree's learning core: the actor-critic in tch (Gaussian policy,
//! learnable σ, separate critic, observation normaliser), rollout storage
//! with the parents' labels, GAE, PPO with parental BC on μ and σ, the blend
//! schedules, checkpoints, the training log and the in-process runner.
//!
//! It knows nothing of processes or IPC: envs come in through
//! [`runner::VecEnvironment`].
//!
//! | module | holds |
//! | --- | --- |
//! | [`policy`] | the actor-critic and its observation normaliser |
//! | [`actor`] | a policy acting: its mean or seeded samples |
//! | [`storage`] | rollout storage with the parents' labels; GAE |
//! | [`ppo`], [`adam`] | the combined loss and its update; Adam with its state in tensors |
//! | [`label`] | who labels a rollout (DAgger relabelling by the parents) |
//! | [`runner`] | the training loop over any [`runner::VecEnvironment`] |
//! | [`session`] | one training session: folder, resume, budget, checkpoints |
//! | [`checkpoint`], [`folder`], [`folder_lock`] | checkpoints, the run folder, one writer per folder |
//! | [`log`], [`tb`] | `metrics.csv` and TensorBoard events |
//! | [`pendulum`] | Pendulum-v1, PPO's sanity task |
//! | [`error`] | the crate's error |

pub mod actor;
pub mod adam;
pub mod checkpoint;
pub mod error;
pub mod folder;
pub mod folder_lock;
pub mod label;
pub mod log;
pub mod pendulum;
pub mod policy;
pub mod ppo;
pub mod runner;
pub mod session;
pub mod storage;
pub mod tb;

pub use actor::PolicyActor;
pub use checkpoint::{EnvSpec, Manifest};
pub use error::LearnError;
pub use folder::RunFolder;
pub use label::{Expert, InProcessParents, Labeller};
pub use policy::{ActorCritic, Dist};
pub use ppo::{Ppo, UpdateStats};
pub use runner::{Curricula, IterationReport, Runner, RunnerConfig, VecEnvironment};
pub use storage::RolloutStorage;

/// CUDA devices libtorch sees here (0 without a GPU or driver): what a
/// worker declares to the manager.
pub fn cuda_devices() -> u32 {
    u32::try_from(tch::Cuda::device_count()).unwrap_or(0)
}
