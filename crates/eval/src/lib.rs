//! Policies run in process, beside the process graph that trains them:
//!
//! * [`inprocess`]: a `VecEnv` as the learner's `VecEnvironment` (what
//!   `pedigree train` and `bench pipeline` step, where a job's graph feeds
//!   the same trait from shared memory);
//! * [`scorer`]: `pedigree eval`'s scoring of a checkpoint on terrains, the
//!   rows of the report the worker, the benchmarks and the reports read.

pub mod inprocess;
pub mod scorer;

pub use inprocess::SimEnv;
pub use scorer::{checked_ladder_plan, ladder_of_checkpoint, score_terrains};
