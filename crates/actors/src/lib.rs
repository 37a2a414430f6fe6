//! The process bodies of one training job and their plumbing: sim actors
//! (`pedigree sim`), expert actors (`pedigree expert`), the learner
//! (`pedigree learn`) and the launcher that spawns and supervises them
//! (`pedigree launch`), talking over iceoryx2 shared memory (the contracts
//! are in `pedigree_proto::ipc`), and per-process metrics with `pedigree top`.
//!
//! | module | holds |
//! | --- | --- |
//! | [`sim`] | `pedigree sim`: envs stepped on batches of actions |
//! | [`expert`] | `pedigree expert`: one parent labelling every batch |
//! | [`learner`] | `pedigree learn`: the roster of sim actors, the label join, the training session |
//! | [`launcher`] | `pedigree launch`: the graph spawned and supervised |
//! | [`ipc`] | iceoryx2 nodes and services, the layout check, job cleanup |
//! | [`metrics`], [`top`] | per-process metrics records; `pedigree top` |
//! | [`pingpong`] | the transport's floor, measured |

mod drops;
pub mod expert;
pub mod ipc;
pub mod launcher;
pub mod learner;
pub mod metrics;
pub mod pingpong;
pub mod sim;
pub mod top;
