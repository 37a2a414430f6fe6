//! pedigree's simulator: the pup (a 12-dof quadruped from URDF) on terrains
//! generated from genomes, fetching treats under the PG-1 curriculum, in
//! rapier3d worlds batched as a [`VecEnv`].
//!
//! It knows nothing of processes or IPC: [`VecEnv::step`] writes into slices
//! the caller owns.

pub mod curriculum;
pub mod decomposition;
pub mod disk_cache;
pub mod env;
pub mod error;
pub mod ladder;
pub mod render;
pub mod robot;
pub mod score;
pub mod solver;
pub mod stand;
pub mod terrain;
pub mod vec_env;

pub use curriculum::Curriculum;
pub use env::{
    EnvSnapshot, EnvStats, EnvTerrain, EpisodeEnd, EpisodeEnds, PupEnv, RewardTerms, StepInfo,
};
pub use error::SimError;
pub use ladder::{BatchPolicy, LadderPlan, SaturateScore};
pub use robot::{LinkVisuals, RobotHandles, RobotModel, Visual, VisualShape};
pub use score::{EpisodeOutcome, LadderScore, RungPoint};
pub use stand::{stand_check, StandReport, StandVerdict};
pub use terrain::{generate, HeightMap};
pub use vec_env::{EnvMut, StepBuffers, StepOutputs, StepSummary, TerrainScore, VecEnv};
