//! Writes the seeds of `fuzz/corpus/` that are not copies of files in the
//! repository: encoded control-plane messages and a small checkpoint
//! bundle. Run once after a wire change (`tests/bench/fuzz.sh` says how):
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
        phase: "train".into(),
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
}
