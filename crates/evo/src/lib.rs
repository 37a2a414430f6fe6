//! The evolution of PG-1 as plain data and functions: the pedigree (a DAG
//! of species), the records of a run, the job specs, and the selection
//! policies that read a run's state and pick its next job (the
//! evolution's, with the co-evolving terrain pool, its niches, novelty and
//! minimal criterion, and the sweep's). No storage, no network, no
//! plotting: `pedigree-runtime` keeps these records in SQLite and moves
//! the jobs over zenoh; `pedigree-report` draws them.
//!
//! | module | holds |
//! | --- | --- |
//! | [`config`] | the evolution config (`configs/*.toml`) |
//! | [`dag`] | the pedigree: species and their parents |
//! | [`ids`] | species, terrain and job ids |
//! | [`records`] | terrains, species, edges, evaluations, jobs |
//! | [`job`] | what a worker is asked to do, its progress, its scores |
//! | [`selection`] | the evolutionary MDP: state, actions, niches, the default policy |
//! | [`pool`] | the terrain pool: minimal criterion, novelty, admission, ANNECS |
//! | [`sweep`] | PG-1's transition sweep: its config and its policy |
//! | [`run`] | a run as the manager opens it |
//! | [`estimate`] | a run's jobs and their cost before it runs (`--dry-run`) |

pub mod config;
pub mod dag;
pub mod estimate;
pub mod ids;
pub mod job;
pub mod pool;
pub mod records;
pub mod run;
pub mod selection;
pub mod sweep;

#[cfg(test)]
mod fixtures;

pub use config::EvolveConfig;
pub use ids::{JobId, SpeciesId, TerrainId};
pub use run::RunDefinition;
