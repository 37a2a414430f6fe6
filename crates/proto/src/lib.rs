//! pedigree's contracts: the config schema and its validation, the terrain
//! genome, the observation layout (with the hash every process checks), why
//! episodes end, and the terrain score with its interval.
//!
//! This crate depends on nothing of pedigree's; everything else depends on it.

pub mod commands;
pub mod config;
pub mod episode;
pub mod error;
pub mod ipc;
pub mod metrics_addr;
pub mod name;
pub mod obs;
pub mod score;
pub mod terrain;
pub mod train;

pub use config::{
    CurriculumConfig, EnvConfig, JointModel, MeshCollision, ObsConfig, PdLaw, PgsIterations,
    PhysicsConfig, RewardWeights, RobotConfig, TaskConfig, TerrainLevelsConfig,
};
pub use episode::{EpisodeEnd, EpisodeEnds, RecentEnds};
pub use error::ConfigError;
pub use metrics_addr::{MetricsAddr, MetricsAddrError};
pub use name::{Name, NameError};
pub use obs::{ObsField, ObsLayout};
pub use score::{t_quantile_975, Censoring, ScoreInterval, TerrainEval, Verdict};
pub use terrain::{MutationDirection, TerrainGenome, TerrainKind, TerrainParams};
pub use train::{
    Activation, BlendSchedule, BudgetConfig, CheckpointRef, ExpertConfig, GraphConfig, LrSchedule,
    PolicyConfig, PpoConfig, SimActorPlan, SimGroupConfig, StdParam, TrainConfig,
};
