//! pedigree's simulator: the pup (a 12-dof quadruped from URDF) on terrains
//! generated from genomes, fetching treats under the PG-1 curriculum, in
//! rapier3d worlds batched as a [`VecEnv`].
//!
//! It knows nothing of processes or IPC: [`VecEnv::step`] writes into slices
//! the caller owns.
//!
//! | module | holds |
//! | --- | --- |
//! | [`vec_env`] | `B` envs in worlds of `pups_per_world`, stepped on threads; snapshots, per-terrain figures |
//! | [`env`] | one pup: action, physics, rewards, end cause, observation |
//! | [`robot`] | the robot from URDF, its handles in a world, visuals, checks |
//! | [`terrain`] | heightfields from genomes |
//! | [`curriculum`] | PG-1's treat curriculum (eq. 1) |
//! | [`ladder`], [`score`] | the scoring protocols and the d\* estimator |
//! | [`stand`], [`solver`] | does the robot stand; the PGS iteration count for `"auto"` |
//! | [`decomposition`], [`disk_cache`] | convex decompositions of meshes, cached on disk |
//! | [`saved`] | the envs' whole state as bytes, for checkpoints that keep episodes going |
//! | [`render`] | a terrain as a PNG |
//! | [`error`] | the crate's error |

pub mod curriculum;
pub mod decomposition;
pub mod disk_cache;
pub mod env;
pub mod error;
pub mod ladder;
pub mod render;
pub mod robot;
pub mod saved;
pub mod score;
pub mod solver;
pub mod stand;
pub mod terrain;
pub mod vec_env;

pub use curriculum::Curriculum;
pub use env::{EnvSnapshot, EnvStats, EnvTerrain, PupEnv, StepInfo};
pub use error::SimError;
pub use ladder::BatchPolicy;
pub use robot::{LinkVisuals, RobotHandles, RobotModel, Visual, VisualShape};
pub use score::EpisodeOutcome;
pub use stand::{stand_check, StandReport, StandVerdict};
pub use terrain::{generate, HeightMap};
pub use vec_env::{EnvMut, StepBuffers, StepOutputs, StepSummary, TerrainScore, VecEnv};
