//! pedigree's contracts: the config schema and its validation, the terrain
//! genome, the observation layout (with the hash every process checks), why
//! episodes end, and the terrain score with its interval.
//!
//! This crate depends on nothing of pedigree's; everything else depends on it.
//!
//! | module | holds |
//! | --- | --- |
//! | [`config`] | the env config (`[env]`): physics, robot, task, observations, map; validation naming the field |
//! | [`reward`] | the reward terms, listed once: their weights, per-step values and names |
//! | [`train`] | the job config: policy, PPO, blend schedule, budget, parents, process graph |
//! | [`base`] | a job file laid over the base file it names |
//! | [`terrain`] | the terrain genome |
//! | [`obs`] | the observation layout and its hash |
//! | [`episode`] | why episodes end: names, wire codes, the recent-ends window |
//! | [`score`] | d\* with its interval, the shown / not-shown rule |
//! | [`eval`] | `pedigree eval --json`'s report and the ladder plan |
//! | [`ipc`] | the iceoryx2 wire of one job's process graph |
//! | [`commands`] | the arguments one process builds into another's argv |
//! | [`name`] | the one rule for names that become paths and services |
//! | [`metrics_addr`] | where a process serves its Prometheus metrics |
//! | [`error`] | config errors naming the file and the field |

pub mod base;
pub mod commands;
pub mod config;
pub mod episode;
pub mod error;
pub mod eval;
pub mod ipc;
pub mod metrics_addr;
pub mod name;
pub mod obs;
pub mod reward;
pub mod score;
pub mod terrain;
pub mod train;

pub use config::{
    CurriculumConfig, EnvConfig, JointModel, MeshCollision, ObsConfig, PdLaw, PgsIterations,
    PhysicsConfig, RobotConfig, TaskConfig, TerrainLevelsConfig,
};
pub use episode::{EpisodeEnd, EpisodeEnds, RecentEnds};
pub use error::ConfigError;
pub use metrics_addr::{MetricsAddr, MetricsAddrError};
pub use name::{Name, NameError};
pub use obs::{ObsField, ObsLayout};
pub use reward::{RewardTerm, RewardTerms, RewardWeights};
pub use score::{t_quantile_975, Censoring, ScoreInterval, TerrainEval, Verdict};
pub use terrain::{MutationDirection, TerrainGenome, TerrainKind, TerrainParams};
pub use train::{
    Activation, BlendSchedule, BudgetConfig, CheckpointRef, ExpertConfig, GraphConfig, LrSchedule,
    PolicyConfig, PpoConfig, SimActorPlan, SimGroupConfig, StdParam, TrainConfig,
};
