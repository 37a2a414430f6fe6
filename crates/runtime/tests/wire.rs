//! The manager's wire against a real zenoh peer: malformed, oversized and
//! stale messages are dropped or refused and counted, never a crash, and
//! the manager keeps answering.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use pedigree_evo::{EvolveConfig, RunDefinition};
use pedigree_runtime::control::{self, Keys};
use pedigree_runtime::manager::{self, ManagerOptions};
use pedigree_runtime::store::{self, Store};
use pedigree_runtime::wire::{self, Ack, ClaimReply, ClaimRequest, JobReport, Lease, Outcome};

const CONFIG: &str = r#"
name = "wire"
[control]
listen = "tcp/127.0.0.1:17510"
[[pool.terrains]]
kind = "flat"
difficulty = 0.0
[specialist]
schedule = { kind = "constant", weight = 0.0 }
budget = { iterations = 3 }
[child]
schedule = { kind = "exp", lambda = 0.9 }
budget = { iterations = 3 }
"#;

async fn ask(s: &zenoh::Session, key: &str, payload: Vec<u8>) -> Option<Vec<u8>> {
    let replies = s
        .get(key)
        .payload(payload)
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(sample) = r.result() {
            return Some(sample.payload().to_bytes().into_owned());
        }
    }
    None
}

#[test]
fn bad_messages_are_dropped_and_counted_and_stale_results_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("wire.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let run = RunDefinition::evolution(EvolveConfig::from_file(&config).unwrap());
    let opts = ManagerOptions {
        out: dir.path().to_path_buf(),
        listen: None,
    };
    let manager = {
        let stop = stop.clone();
        std::thread::spawn(move || manager::run(run, &opts, stop))
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let cfg = control::session_config(None, None, Some("tcp/127.0.0.1:17510")).unwrap();
        let s = zenoh::open(cfg).await.unwrap();
        let keys = Keys::new("wire");
        // Wait for the manager's token.
        loop {
            let r = s
                .liveliness()
                .get(keys.manager())
                .timeout(Duration::from_secs(1))
                .await
                .unwrap();
            if let Ok(reply) = r.recv_async().await {
                if reply.result().is_ok() {
                    break;
                }
            }
        }
        // Garbage, a truncated claim and an oversized progress message.
        assert_eq!(ask(&s, &keys.claim(), vec![0xff; 7]).await, None);
        let good = wire::encode(&ClaimRequest {
            worker: "w".into(),
            host: "h".into(),
        });
        assert_eq!(
            ask(&s, &keys.claim(), good[..good.len() - 1].to_vec()).await,
            None
        );
        s.put(keys.progress("w"), vec![0u8; wire::MAX_CONTROL_BYTES + 1])
            .await
            .unwrap();
        // It still answers a good claim.
        let reply = ask(&s, &keys.claim(), good.clone()).await.expect("a reply");
        let ClaimReply::Job { lease, spec } =
            wire::decode::<ClaimReply>(&reply, wire::MAX_CONTROL_BYTES).unwrap()
        else {
            panic!("expected a job");
        };
        assert_eq!(spec.kind(), "specialist");
        // A result under another attempt is refused; a failure under the
        // lease is accepted, and its duplicate is refused (already released).
        let stale = JobReport {
            worker: "w".into(),
            lease: Lease {
                attempt: lease.attempt + 5,
                ..lease.clone()
            },
            outcome: Outcome::Failed { reason: "x".into() },
        };
        let ack = ask(&s, &keys.report(), wire::encode(&stale)).await.unwrap();
        assert!(matches!(
            wire::decode::<Ack>(&ack, wire::MAX_CONTROL_BYTES).unwrap(),
            Ack::Refused(_)
        ));
        let real = JobReport {
            lease: lease.clone(),
            ..stale.clone()
        };
        let ack = ask(&s, &keys.report(), wire::encode(&real)).await.unwrap();
        assert_eq!(
            wire::decode::<Ack>(&ack, wire::MAX_CONTROL_BYTES).unwrap(),
            Ack::Accepted
        );
        let ack = ask(&s, &keys.report(), wire::encode(&real)).await.unwrap();
        assert!(matches!(
            wire::decode::<Ack>(&ack, wire::MAX_CONTROL_BYTES).unwrap(),
            Ack::Refused(_)
        ));
        // An upload whose bytes do not match its hash is refused.
        let up = wire::Upload {
            kind: wire::BlobKind::Checkpoint,
            sha256: "0".repeat(64),
            bytes: vec![1, 2, 3],
        };
        let ack = ask(&s, &keys.upload(), wire::encode(&up)).await.unwrap();
        assert!(matches!(
            wire::decode::<Ack>(&ack, wire::MAX_CONTROL_BYTES).unwrap(),
            Ack::Refused(_)
        ));
        // A blob name that is not a sha256 is simply missing.
        let r = ask(&s, &keys.blob("not-a-sha"), Vec::new()).await.unwrap();
        assert!(matches!(
            wire::decode::<wire::BlobReply>(&r, wire::MAX_BLOB_BYTES).unwrap(),
            wire::BlobReply::Missing(_)
        ));
        tokio::time::sleep(Duration::from_millis(300)).await;
        s.close().await.unwrap();
    });
    stop.store(true, Ordering::Relaxed);
    manager.join().unwrap().unwrap();
    let store = Store::open_read_only(&store::store_path(&dir.path().join("wire"))).unwrap();
    assert_eq!(store.meta("malformed").unwrap().as_deref(), Some("3"));
    let jobs = store.jobs().unwrap();
    assert_eq!(jobs[0].failures.len(), 1, "{:?}", jobs[0].failures);
}
