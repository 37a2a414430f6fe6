//! The outer loop of PG-1: a manager that keeps the pedigree (a DAG of
//! species), the co-evolving terrain pool and the job queue in a SQLite
//! store, and workers that claim jobs over zenoh, run them as process
//! graphs through `pedigree launch`, and attach their children back.

pub mod blob;
pub mod config;
pub mod control;
pub mod dag;
pub mod evolve;
pub mod manager;
pub mod msg;
pub mod proc;
pub mod selection;
pub mod snapshot;
pub mod store;
pub mod sweep;
pub mod worker;

pub use config::EvolveConfig;
