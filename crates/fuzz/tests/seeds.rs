//! Writes the seeds of `fuzz/corpus/` that are not copies of files in the
//! repository: encoded control-plane messages, a small checkpoint bundle,
//! IPC messages laid out as the sim, learner and experts write them, and
//! the weights of a small policy as the checkpoint writer writes them. Run once after a wire change (`tests/bench/fuzz.sh` says how):
//! `cargo test -p pedigree-fuzz --test seeds -- --ignored`.

use std::path::Path;

use pedigree_evo::JobId;
use pedigree_runtime::wire::{
    encode, Ack, BlobKind, BlobReply, ClaimReply, ClaimRequest, JobReport, Lease, Outcome, Upload,
};

fn write(dir: &Path, name: &str, bytes: &[u8]) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(name), bytes).unwrap();
}

/// `kind` is the first byte `wire_message` reads to pick the message type.
fn message(kind: u8, body: Vec<u8>) -> Vec<u8> {
    std::iter::once(kind).chain(body).collect()
}

#[test]
#[ignore = "writes fuzz/corpus seeds; run by hand after a wire change"]
fn write_generated_seeds() {
    let fuzz = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus");
    let wire = fuzz.join("wire");
    let lease = Lease {
        job: JobId(3),
        attempt: 2,
        lease_s: 60.0,
        key: 0x9e37_79b9_7f4a_7c15,
    };
    let claim = ClaimRequest {
        worker: "w1".into(),
        host: "node7".into(),
        session: "a1b2c3d4e5f60718".into(),
        resources: Default::default(),
    };
    write(&wire, "claim_request", &message(0, encode(&claim)));
    write(
        &wire,
        "claim_reply_wait",
        &message(1, encode(&ClaimReply::Wait { retry_s: 0.5 })),
    );
    write(
        &wire,
        "claim_reply_done",
        &message(1, encode(&ClaimReply::Done)),
    );
    let report = JobReport {
        worker: "w1".into(),
        lease: lease.clone(),
        outcome: Outcome::Failed {
            reason: "out of memory".into(),
        },
    };
    write(&wire, "job_report_failed", &message(2, encode(&report)));
    write(&wire, "ack_accepted", &message(3, encode(&Ack::Accepted)));
    write(
        &wire,
        "ack_refused",
        &message(3, encode(&Ack::Refused("stale lease".into()))),
    );
    let upload = Upload {
        kind: BlobKind::TrainingLog,
        sha256: "ab".repeat(32),
        bytes: b"iteration,reward\n1,0.5\n".to_vec(),
    };
    write(&wire, "upload_log", &message(4, encode(&upload)));
    write(
        &wire,
        "blob_found",
        &message(5, encode(&BlobReply::Found(vec![1, 2, 3, 4]))),
    );
    write(
        &wire,
        "blob_missing",
        &message(5, encode(&BlobReply::Missing("no such blob".into()))),
    );
    let progress = pedigree_evo::job::Progress {
        worker: "w1".into(),
        job: JobId(3),
        attempt: 2,
        lease_key: 0x9e37_79b9_7f4a_7c15,
        phase: pedigree_evo::job::Phase::Train,
        iteration: 40,
        iterations: 100,
        steps_per_s: 1234.5,
    };
    write(&wire, "progress", &message(6, encode(&progress)));

    // A bundle of a real manifest with 64 bytes of weights that hash as it says.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let manifest_text =
        std::fs::read_to_string(fuzz.join("manifest/policy.json")).expect("the manifest seed");
    let weights = vec![7u8; 64];
    let mut m: serde_json::Value = serde_json::from_str(&manifest_text).unwrap();
    m["weights"]["sha256"] = pedigree_learn::checkpoint::sha256_hex(&weights).into();
    m["weights"]["file"] = "policy.safetensors".into();
    std::fs::write(dir.join("policy.safetensors"), &weights).unwrap();
    std::fs::write(dir.join("policy.json"), serde_json::to_vec(&m).unwrap()).unwrap();
    let bundle = pedigree_runtime::blob::pack_checkpoint(&dir.join("policy.json")).unwrap();
    write(&fuzz.join("bundle"), "small_bundle", &bundle);

    write_ipc_seeds(&fuzz.join("ipc"));
    write_weights_seed(&fuzz.join("weights"));
}

/// An `ipc_message` input: kind, the receiver's sizes, header, payload.
fn ipc_input<H: bytemuck::Pod>(kind: u8, sizes: [u8; 3], header: &H, payload: &[u8]) -> Vec<u8> {
    let mut out = vec![kind, sizes[0], sizes[1], sizes[2]];
    out.extend_from_slice(bytemuck::bytes_of(header));
    out.extend_from_slice(payload);
    out
}

fn write_ipc_seeds(dir: &Path) {
    use pedigree_fuzz::ipc_kind;
    use pedigree_proto::ipc::{
        ActionHeader, ActionKind, BatchHeader, BatchKind, BatchLayout, LabelHeader, LabelLayout,
        IPC_LAYOUT_VERSION,
    };
    // The receiver's sizes: 5 obs, 3 envs, 2 actions.
    let sizes = [5u8, 3, 2];
    let (d, b, a) = (5usize, 3usize, 2usize);
    let batch = |kind: BatchKind, seq: u64| BatchHeader {
        layout_version: IPC_LAYOUT_VERSION,
        kind: kind as u32,
        layout_hash: 0x1234_5678_9abc_def0,
        actor_id: 1,
        pid: 4242,
        seq,
        envs: b as u32,
        obs_dim: d as u32,
        action_dim: a as u32,
        flags: 0,
        policy_version: seq,
        sent_ns: 1_000_000 + seq,
    };
    let layout = BatchLayout {
        envs: b,
        obs_dim: d,
    };
    let mut words = vec![0u32; layout.bytes() / 4];
    {
        let sec = layout
            .split_mut(bytemuck::cast_slice_mut(&mut words))
            .unwrap();
        for (i, o) in sec.obs.iter_mut().enumerate() {
            *o = i as f32 * 0.1 - 0.5;
        }
        sec.reward.copy_from_slice(&[0.1, -0.2, 0.3]);
        sec.distance.copy_from_slice(&[1.0, 1.5, 2.0]);
        sec.terrain.copy_from_slice(&[0, 1, 0]);
        sec.level.copy_from_slice(&[0, 4, 9]);
        sec.terminated.copy_from_slice(&[0, 1, 0]);
        sec.truncated.copy_from_slice(&[0, 0, 1]);
        // Env 1 ended by base contact, env 2 by its time limit.
        use pedigree_proto::EpisodeEnd;
        let (contact, limit) = (EpisodeEnd::BaseContact, EpisodeEnd::TimeLimit);
        sec.ended
            .copy_from_slice(&[0, contact.wire_code(), limit.wire_code()]);
    }
    let payload: &[u8] = bytemuck::cast_slice(&words);
    let k = ipc_kind::BATCH;
    write(
        dir,
        "batch_step",
        &ipc_input(k, sizes, &batch(BatchKind::Step, 8), payload),
    );
    write(
        dir,
        "batch_fresh",
        &ipc_input(k, sizes, &batch(BatchKind::Fresh, 1), payload),
    );
    write(
        dir,
        "batch_hello",
        &ipc_input(k, sizes, &batch(BatchKind::Hello, 0), &[]),
    );
    write(
        dir,
        "batch_bye",
        &ipc_input(k, sizes, &batch(BatchKind::Bye, 9), &[]),
    );
    write(
        dir,
        "batch_saved",
        &ipc_input(k, sizes, &batch(BatchKind::Saved, 9), &[]),
    );

    let act = |kind: ActionKind| ActionHeader {
        layout_version: IPC_LAYOUT_VERSION,
        kind: kind as u32,
        layout_hash: 0x1234_5678_9abc_def0,
        seq: 8,
        policy_version: 3,
        epoch: 2,
        service_ns: 40_000,
    };
    let actions: Vec<f32> = (0..b * a).map(|i| i as f32 * 0.25 - 0.5).collect();
    let k = ipc_kind::ACTIONS;
    let bytes = |v: &[f32]| bytemuck::cast_slice::<f32, u8>(v).to_vec();
    write(
        dir,
        "actions_act",
        &ipc_input(k, sizes, &act(ActionKind::Act), &bytes(&actions)),
    );
    write(
        dir,
        "actions_restart",
        &ipc_input(
            k,
            sizes,
            &act(ActionKind::Restart),
            &bytes(&[1.0, 1.5, 2.0, 0.0, 4.0, 9.0]),
        ),
    );
    write(
        dir,
        "actions_stop",
        &ipc_input(k, sizes, &act(ActionKind::Stop), &[]),
    );
    write(
        dir,
        "actions_save",
        &ipc_input(k, sizes, &act(ActionKind::Save), &[]),
    );
    write(
        dir,
        "actions_load",
        &ipc_input(
            k,
            sizes,
            &act(ActionKind::Load),
            &bytes(&[1.0, 1.5, 2.0, 0.0, 4.0, 9.0]),
        ),
    );

    let labels = LabelLayout {
        count: 2,
        action_dim: a,
    };
    let mut words = vec![0u32; labels.bytes() / 4];
    {
        let (rows, mu, sigma) = labels
            .split_mut(bytemuck::cast_slice_mut(&mut words))
            .unwrap();
        rows.copy_from_slice(&[0, 2]);
        mu.copy_from_slice(&[0.1, -0.1, 0.2, -0.2]);
        sigma.copy_from_slice(&[0.5, 0.5, 0.4, 0.4]);
    }
    let header = LabelHeader {
        layout_version: IPC_LAYOUT_VERSION,
        expert: 1,
        actor_id: 1,
        pid: 4242,
        seq: 8,
        count: 2,
        action_dim: a as u32,
    };
    write(
        dir,
        "labels",
        &ipc_input(
            ipc_kind::LABELS,
            sizes,
            &header,
            bytemuck::cast_slice(&words),
        ),
    );
}

/// The weights of `weights_policy`, written by libtorch's safetensors writer
/// as every checkpoint is.
fn write_weights_seed(dir: &Path) {
    // A fixed torch seed and the tensors in name order (`variables()` is a
    // hash map), so that a rerun writes the same bytes.
    tch::manual_seed(0);
    let policy = pedigree_fuzz::weights_policy();
    let mut tensors: Vec<(String, tch::Tensor)> = policy.vs.variables().into_iter().collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    std::fs::create_dir_all(dir).unwrap();
    tch::Tensor::write_safetensors(&tensors, dir.join("small_policy.safetensors")).unwrap();
}
