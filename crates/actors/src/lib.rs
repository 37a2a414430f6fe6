//! The process bodies of one training job and their plumbing: sim actors
//! (`pedigree sim`), expert actors (`pedigree expert`), the learner
//! (`pedigree learn`) and the launcher that spawns and supervises them
//! (`pedigree launch`), talking over iceoryx2 shared memory (the contracts
//! are in `pedigree_proto::ipc`), and per-process metrics with `pedigree top`.

mod drops;
pub mod expert;
pub mod ipc;
pub mod launcher;
pub mod learner;
pub mod metrics;
pub mod pingpong;
pub mod sim;
pub mod top;
