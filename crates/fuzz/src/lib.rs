//! Every decoder of outside bytes, as one function per fuzz target: the
//! `cargo fuzz` targets in `fuzz/` call these, and `tests/replay.rs` runs
//! every file of their corpora and regressions through them on stable, so
//! CI keeps what the fuzzer found without the fuzzer.
//!
//! Each function must not panic on any input, and says whether the input
//! was accepted (the replay test checks that every seed, a real file, is).
//! Where a decode succeeds, what it decoded must encode and decode again to
//! the same thing.

use std::path::Path;

use pedigree_runtime::wire::{
    self, Ack, BlobReply, ClaimReply, ClaimRequest, JobReport, Upload, MAX_BLOB_BYTES,
    MAX_CONTROL_BYTES,
};
use serde::de::DeserializeOwned;
use serde::Serialize;

/// The fuzz targets, by name (a folder of `fuzz/corpus/` each).
pub const TARGETS: [&str; 6] = ["wire", "config", "genome", "bundle", "manifest", "episode"];

/// Runs `data` through target `name`'s decoder; whether it was accepted.
pub fn run(name: &str, data: &[u8]) -> bool {
    match name {
        "wire" => wire_message(data),
        "config" => config_toml(data),
        "genome" => genome(data),
        "bundle" => bundle(data),
        "manifest" => manifest(data),
        "episode" => episode(data),
        _ => panic!("no fuzz target `{name}`"),
    }
}

/// One control-plane message: the first byte picks which of the seven
/// kinds the rest is decoded as (the manager's, the worker's and the
/// progress subscriber's).
pub fn wire_message(data: &[u8]) -> bool {
    let Some((&kind, bytes)) = data.split_first() else {
        return false;
    };
    match kind % 7 {
        0 => round_trip::<ClaimRequest>(bytes, MAX_CONTROL_BYTES),
        1 => round_trip::<ClaimReply>(bytes, MAX_CONTROL_BYTES),
        2 => round_trip::<JobReport>(bytes, MAX_CONTROL_BYTES),
        3 => round_trip::<Ack>(bytes, MAX_CONTROL_BYTES),
        4 => round_trip::<Upload>(bytes, MAX_BLOB_BYTES),
        5 => round_trip::<BlobReply>(bytes, MAX_BLOB_BYTES),
        _ => round_trip::<pedigree_evo::job::Progress>(bytes, MAX_CONTROL_BYTES),
    }
}

/// Decodes `bytes` as a `T`; a message that decodes re-encodes to bytes
/// that decode and encode to the same bytes (compared as bytes, so a NaN
/// in a float field still compares equal).
fn round_trip<T: Serialize + DeserializeOwned>(bytes: &[u8], limit: usize) -> bool {
    let Ok(msg) = wire::decode::<T>(bytes, limit) else {
        return false;
    };
    let once = wire::encode(&msg);
    let again: T = wire::decode(&once, usize::MAX).expect("an encoded message decodes");
    assert_eq!(
        wire::encode(&again),
        once,
        "a message changed on a round trip"
    );
    true
}

/// The four TOML configs a user writes: env, job, evolution, sweep.
/// Accepted when one of the four takes it.
pub fn config_toml(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let origin = Path::new("fuzz.toml");
    let env = pedigree_proto::EnvConfig::from_toml_str(text, origin).is_ok();
    let job = pedigree_proto::TrainConfig::from_toml_str(text, origin).is_ok();
    let evolve = pedigree_evo::EvolveConfig::from_toml_str(text, origin).is_ok();
    let sweep = pedigree_evo::sweep::SweepConfig::from_toml_str(text, origin).is_ok();
    env || job || evolve || sweep
}

/// A terrain genome as written on the command line (`kind:difficulty[:seed]`).
pub fn genome(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(g) = text.parse::<pedigree_proto::TerrainGenome>() else {
        return false;
    };
    // What parses, prints and parses back to itself.
    let printed = g.to_string();
    let back: pedigree_proto::TerrainGenome = printed.parse().expect("a printed genome parses");
    assert_eq!(
        back.to_string(),
        printed,
        "a genome changed on a round trip"
    );
    true
}

/// A checkpoint bundle, as a worker or the manager receives it.
pub fn bundle(data: &[u8]) -> bool {
    pedigree_runtime::blob::check_bundle(data).is_ok()
}

/// A checkpoint manifest (`*.json` beside the weights).
pub fn manifest(data: &[u8]) -> bool {
    pedigree_learn::checkpoint::parse_manifest(data, Path::new("fuzz.json")).is_ok()
}

/// A recording (`episode.json`), as `pedigree record`'s reader checks it.
pub fn episode(data: &[u8]) -> bool {
    serde_json::from_slice::<pedigree_viewer::EpisodeFile>(data).is_ok_and(|f| f.validate().is_ok())
}
