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
pub const TARGETS: [&str; 9] = [
    "wire", "config", "genome", "bundle", "manifest", "episode", "ipc", "weights", "name",
];

/// Runs `data` through the decoder of the fuzz target named `target`; whether it was accepted.
pub fn run(target: &str, data: &[u8]) -> bool {
    match target {
        "wire" => wire_message(data),
        "config" => config_toml(data),
        "genome" => genome(data),
        "bundle" => bundle(data),
        "manifest" => manifest(data),
        "episode" => episode(data),
        "ipc" => ipc_message(data),
        "weights" => weights(data),
        "name" => name(data),
        _ => panic!("no fuzz target `{target}`"),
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

/// Which IPC message an [`ipc_message`] input holds (its first byte, mod 3).
pub mod ipc_kind {
    /// An obs batch, as the learner and the experts read it.
    pub const BATCH: u8 = 0;
    /// An action message, as a sim actor reads it.
    pub const ACTIONS: u8 = 1;
    /// A label message, as the learner reads it.
    pub const LABELS: u8 = 2;
}

/// One iceoryx2 message of a job's process graph, header and payload as
/// another process could have written them into shared memory. The input
/// is: the kind ([`ipc_kind`]); the receiver's own sizes, one byte each
/// (obs size, its envs, action size); the header's bytes (`repr(C)`,
/// native endian); the payload.
pub fn ipc_message(data: &[u8]) -> bool {
    use pedigree_proto::ipc::{
        read_actions, read_batch, read_labels, ActionHeader, BatchHeader, BatchMessage, LabelHeader,
    };
    let [kind, obs_dim, envs, action_dim, rest @ ..] = data else {
        return false;
    };
    let (obs_dim, envs, action_dim) = (*obs_dim as usize, *envs as usize, *action_dim as usize);
    // Shared memory hands payloads over 8-aligned; so does this copy.
    fn aligned(bytes: &[u8]) -> Vec<u64> {
        let mut words = vec![0u64; bytes.len().div_ceil(8)];
        bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        words
    }
    fn split<H: bytemuck::Pod>(rest: &[u8]) -> Option<(H, Vec<u64>, usize)> {
        let n = std::mem::size_of::<H>();
        let header = bytemuck::pod_read_unaligned(rest.get(..n)?);
        Some((header, aligned(&rest[n..]), rest.len() - n))
    }
    match kind % 3 {
        ipc_kind::BATCH => {
            let Some((h, words, len)) = split::<BatchHeader>(rest) else {
                return false;
            };
            let payload = &bytemuck::cast_slice::<u64, u8>(&words)[..len];
            match read_batch(&h, payload, obs_dim) {
                Ok(BatchMessage::Step(sec) | BatchMessage::Fresh { sections: sec, .. }) => {
                    let b = h.envs as usize;
                    assert_eq!(sec.obs.len(), b * obs_dim, "obs section");
                    for section in [
                        sec.reward.len(),
                        sec.distance.len(),
                        sec.terrain.len(),
                        sec.level.len(),
                    ] {
                        assert_eq!(section, b, "a per-env section");
                    }
                    assert_eq!(
                        (sec.terminated.len(), sec.truncated.len(), sec.ended.len()),
                        (b, b, b)
                    );
                    true
                }
                Ok(_) => true,
                Err(_) => false,
            }
        }
        ipc_kind::ACTIONS => {
            let Some((h, words, len)) = split::<ActionHeader>(rest) else {
                return false;
            };
            // The payload is f32s: a ragged tail is not a message.
            if len % 4 != 0 {
                return false;
            }
            let payload = &bytemuck::cast_slice::<u64, f32>(&words)[..len / 4];
            read_actions(&h, payload, envs, action_dim).is_ok()
        }
        _ => {
            let Some((h, words, len)) = split::<LabelHeader>(rest) else {
                return false;
            };
            let payload = &bytemuck::cast_slice::<u64, u8>(&words)[..len];
            let Ok((rows, mu, sigma)) = read_labels(&h, payload, action_dim) else {
                return false;
            };
            let k = h.count as usize;
            assert_eq!(
                (rows.len(), mu.len(), sigma.len()),
                (k, k * action_dim, k * action_dim)
            );
            true
        }
    }
}

/// The policy [`weights`] loads into: 4 obs, 2 actions, one hidden layer of
/// 4 for actor and critic. `seeds.rs` writes its weights as the seed.
pub fn weights_policy() -> pedigree_learn::ActorCritic {
    let cfg = pedigree_proto::PolicyConfig {
        actor_hidden: vec![4],
        critic_hidden: vec![4],
        ..Default::default()
    };
    pedigree_learn::ActorCritic::new(&cfg, 4, 2, tch::Device::Cpu)
}

/// A checkpoint's weights file (safetensors), parsed by libtorch's reader
/// as `pedigree eval` and the workers load it, then fitted to
/// [`weights_policy`].
pub fn weights(data: &[u8]) -> bool {
    thread_local! {
        static POLICY: pedigree_learn::ActorCritic = weights_policy();
    }
    let Ok(tensors) = pedigree_learn::checkpoint::parse_tensors(data) else {
        return false;
    };
    POLICY.with(|policy| pedigree_learn::checkpoint::fit_tensors(policy, &tensors).is_ok())
}

/// A run, job, species or worker name, as a config file or an argv gives
/// it. What is accepted is one plain path component (never `.`, `..` or a
/// separator), not a flag, within the length cap; the job names a worker
/// derives from it are names too; it reads back from JSON as itself.
pub fn name(data: &[u8]) -> bool {
    use pedigree_proto::Name;
    use std::path::Component;
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(name) = Name::new(text) else {
        return false;
    };
    let parts: Vec<Component> = Path::new(name.as_str()).components().collect();
    assert!(
        matches!(parts[..], [Component::Normal(_)]),
        "{name:?} is not one path component: {parts:?}"
    );
    assert!(
        name.len() <= Name::MAX_LEN && !name.starts_with('-'),
        "{name:?}"
    );
    // The longest suffix a worker adds: `-j<u64>a<u32>`.
    let job = name
        .with_suffix(&format!("-j{}a{}", u64::MAX, u32::MAX))
        .unwrap_or_else(|e| panic!("{name:?} makes no job name: {e}"));
    assert!(job.len() <= Name::MAX_LEN, "{job:?}");
    let json = serde_json::to_string(&name).expect("a name is a JSON string");
    let back: Name = serde_json::from_str(&json).expect("a written name reads back");
    assert_eq!(back, name);
    true
}
