//! The outer loop of PG-1 as processes: a manager that keeps a run's
//! records (`pedigree-evo`'s) and its job queue in a SQLite store and
//! answers workers over zenoh, and workers that claim jobs, run them as
//! process graphs through `pedigree launch` and bring their products back.
//!
//! | module | holds |
//! | --- | --- |
//! | [`store`] | the SQLite store: schema, records, the job queue and its leases |
//! | [`blob`] | content-addressed checkpoint bundles and training logs |
//! | [`wire`] | the control plane's messages and their codec |
//! | [`control`] | zenoh sessions, their security and key expressions |
//! | [`credentials`] | a run's own CA and mutual-TLS certificates |
//! | [`front`] | the manager's front door: only TLS hellos reach zenoh's listener |
//! | [`strangers`] | the connections the manager's listener refused, logged once a kind and counted |
//! | [`link`] | a worker's zenoh session, opened anew when the manager goes unheard |
//! | [`disk`] | telling a full disk from other failures |
//! | [`manager`] | `pedigree manager`: the run's state machine and its zenoh loop |
//! | [`worker`] | `pedigree worker`: claim, fetch, run, score, upload, report |
//! | [`evolve`] | `pedigree evolve` / `sweep`: a manager and its workers (local, or Slurm's), with a live display |
//! | [`slurm`] | workers as an `sbatch` array job: submit, follow, cancel |
//! | [`snapshot`] | one consistent read of a run's store, and its status text |
//! | [`verify`] | `pedigree verify`: store, pedigree, jobs, blobs and checkpoints checked whole |
//! | [`proc`] | spawning and stopping child processes |
//! | [`loadtest`] | the manager under N simulated workers: latencies, and nothing lost or doubled |

pub mod blob;
pub mod control;
pub mod credentials;
pub mod disk;
pub mod evolve;
pub mod front;
pub mod link;
pub mod loadtest;
pub mod manager;
pub mod proc;
pub mod slurm;
pub mod snapshot;
pub mod store;
pub mod strangers;
pub mod verify;
pub mod wire;
pub mod worker;
