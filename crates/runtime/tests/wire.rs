//! The manager's wire against real zenoh peers: malformed, oversized and
//! stale messages are dropped or refused and counted, never a crash, and
//! the manager keeps answering; peers without the run's credentials see
//! and change nothing; a lease is bound to its holder's session and key.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pedigree_evo::job::Progress;
use pedigree_evo::{EvolveConfig, JobId, RunDefinition};
use pedigree_runtime::control::{self, Keys, Security};
use pedigree_runtime::credentials::{self, Credentials, Role};
use pedigree_runtime::manager::{self, ManagerOptions};
use pedigree_runtime::store::{self, Store};
use pedigree_runtime::wire::{self, Ack, ClaimReply, ClaimRequest, JobReport, Lease, Outcome};

fn config(name: &str, port: u16) -> String {
    format!(
        r#"
name = "{name}"
[control]
listen = "tls/127.0.0.1:{port}"
[[pool.terrains]]
kind = "flat"
difficulty = 0.0
[[pool.terrains]]
kind = "rough"
difficulty = 0.5
[specialist]
schedule = {{ kind = "constant", weight = 0.0 }}
budget = {{ iterations = 3 }}
[child]
schedule = {{ kind = "exp", lambda = 0.9 }}
budget = {{ iterations = 3 }}
"#
    )
}

/// A manager of run `name` in a thread, listening on `port`.
struct ManagerThread {
    dir: tempfile::TempDir,
    name: String,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<Option<PathBuf>>>>,
}

impl ManagerThread {
    fn start(name: &str, port: u16) -> ManagerThread {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(format!("{name}.toml"));
        std::fs::write(&path, config(name, port)).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let run = RunDefinition::evolution(EvolveConfig::from_file(&path).unwrap());
        let opts = ManagerOptions {
            out: dir.path().to_path_buf(),
            listen: None,
        };
        let thread = {
            let stop = stop.clone();
            std::thread::spawn(move || manager::run(run, &opts, stop))
        };
        ManagerThread {
            dir,
            name: name.into(),
            stop,
            thread: Some(thread),
        }
    }

    fn run_dir(&self) -> PathBuf {
        self.dir.path().join(&self.name)
    }

    /// The run's worker credentials, once the manager has made them.
    fn worker_credentials(&self) -> Credentials {
        let dir = credentials::worker_dir(&self.run_dir());
        for _ in 0..200 {
            if let Ok(c) = Credentials::load(&dir, Role::Worker) {
                return c;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("no credentials in {}", dir.display());
    }

    fn stop(mut self) -> Store {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap().unwrap();
        Store::open_read_only(&store::store_path(&self.run_dir())).unwrap()
    }
}

async fn open(security: Security<'_>, endpoint: &str) -> zenoh::Session {
    let cfg = control::session_config(security, None, Some(endpoint)).unwrap();
    zenoh::open(cfg).await.unwrap()
}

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

async fn wait_for_manager(s: &zenoh::Session, keys: &Keys) {
    // A readiness wait, not a speed bound: a query with no manager yet
    // returns at once, so the tries are paced and the wait has a deadline
    // that a loaded machine's slow start stays well inside.
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while std::time::Instant::now() < deadline {
        let r = s
            .liveliness()
            .get(keys.manager())
            .timeout(Duration::from_secs(1))
            .await
            .unwrap();
        if let Ok(reply) = r.recv_async().await {
            if reply.result().is_ok() {
                return;
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("no manager token within 60 s");
}

/// A worker's session as `pedigree worker` opens it: it waits for the
/// manager, declares its token under `id` and its session, and claims a
/// job. Returns the session, its token and the lease.
async fn worker_with_job(
    security: Security<'_>,
    endpoint: &str,
    keys: &Keys,
    id: &str,
) -> (zenoh::Session, zenoh::liveliness::LivelinessToken, Lease) {
    let w = open(security, endpoint).await;
    wait_for_manager(&w, keys).await;
    let session = w.zid().to_string();
    let token = w
        .liveliness()
        .declare_token(keys.worker(id, &session, 0))
        .await
        .unwrap();
    let reply = ask(&w, &keys.claim(), claim_request(id, &session))
        .await
        .unwrap();
    let ClaimReply::Job { lease, .. } =
        wire::decode::<ClaimReply>(&reply, wire::MAX_CONTROL_BYTES).unwrap()
    else {
        panic!("expected a job");
    };
    (w, token, lease)
}

fn claim_request(worker: &str, session: &str) -> Vec<u8> {
    wire::encode(&ClaimRequest {
        worker: worker.into(),
        host: "h".into(),
        session: session.into(),
        resources: Default::default(),
    })
}

fn ack(bytes: Option<Vec<u8>>) -> Ack {
    wire::decode::<Ack>(&bytes.expect("an answer"), wire::MAX_CONTROL_BYTES).unwrap()
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn bad_messages_are_dropped_and_counted_and_stale_results_refused() {
    let m = ManagerThread::start("wire", 17510);
    let creds = m.worker_credentials();
    rt().block_on(async {
        let s = open(
            Security::Run {
                credentials: &creds,
                run: "wire",
            },
            "tls/127.0.0.1:17510",
        )
        .await;
        let keys = Keys::new("wire");
        wait_for_manager(&s, &keys).await;
        // Garbage, a truncated claim and an oversized progress message.
        assert_eq!(ask(&s, &keys.claim(), vec![0xff; 7]).await, None);
        let good = claim_request("w", "s1");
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
        // A result under another attempt or without the lease's key is
        // refused; a failure under the lease is accepted, and its
        // duplicate is refused (already released).
        let stale = JobReport {
            worker: "w".into(),
            lease: Lease {
                attempt: lease.attempt + 5,
                ..lease.clone()
            },
            outcome: Outcome::Failed { reason: "x".into() },
        };
        let refused = |a: Ack| matches!(a, Ack::Refused(_));
        assert!(refused(ack(
            ask(&s, &keys.report(), wire::encode(&stale)).await
        )));
        let keyless = JobReport {
            lease: Lease {
                key: lease.key ^ 1,
                ..lease.clone()
            },
            ..stale.clone()
        };
        assert!(refused(ack(ask(
            &s,
            &keys.report(),
            wire::encode(&keyless)
        )
        .await)));
        let real = JobReport {
            lease: lease.clone(),
            ..stale.clone()
        };
        assert_eq!(
            ack(ask(&s, &keys.report(), wire::encode(&real)).await),
            Ack::Accepted
        );
        assert!(refused(ack(
            ask(&s, &keys.report(), wire::encode(&real)).await
        )));
        // An upload whose bytes do not match its hash is refused.
        let up = wire::Upload {
            kind: wire::BlobKind::Checkpoint,
            sha256: "0".repeat(64),
            bytes: vec![1, 2, 3],
        };
        assert!(refused(ack(
            ask(&s, &keys.upload(), wire::encode(&up)).await
        )));
        // A blob name that is not a sha256 is simply missing.
        let r = ask(&s, &keys.blob("not-a-sha"), Vec::new()).await.unwrap();
        assert!(matches!(
            wire::decode::<wire::BlobReply>(&r, wire::MAX_BLOB_BYTES).unwrap(),
            wire::BlobReply::Missing(_)
        ));
        tokio::time::sleep(Duration::from_millis(300)).await;
        s.close().await.unwrap();
    });
    let store = m.stop();
    assert_eq!(store.meta("malformed").unwrap().as_deref(), Some("3"));
    let jobs = store.jobs().unwrap();
    assert_eq!(jobs[0].failures.len(), 1, "{:?}", jobs[0].failures);
}

/// What a foreign peer tries: watch everything, fetch a blob it knows the
/// name of, claim, report and upload, and declare a token under a real
/// worker's id and session.
async fn intrude(
    s: &zenoh::Session,
    keys: &Keys,
    victim: (&str, &str),
    lease: &Lease,
    blob: &str,
) -> Vec<String> {
    let seen = Arc::new(Mutex::new(Vec::new()));
    let note = |seen: &Arc<Mutex<Vec<String>>>| {
        let seen = seen.clone();
        move |s: zenoh::sample::Sample| seen.lock().unwrap().push(s.key_expr().to_string())
    };
    let _sub = s
        .declare_subscriber("pedigree/**")
        .callback(note(&seen))
        .await
        .unwrap();
    let _tokens = s
        .liveliness()
        .declare_subscriber("pedigree/**")
        .history(true)
        .callback(note(&seen))
        .await
        .unwrap();
    let r = s
        .liveliness()
        .get("pedigree/**")
        .timeout(Duration::from_secs(1))
        .await
        .unwrap();
    while let Ok(reply) = r.recv_async().await {
        if let Ok(sample) = reply.result() {
            seen.lock()
                .unwrap()
                .push(format!("token {}", sample.key_expr()));
        }
    }
    let mut answers = Vec::new();
    if ask(s, &keys.blob(blob), Vec::new()).await.is_some() {
        answers.push(format!("blob {blob}"));
    }
    if ask(s, &keys.claim(), claim_request(victim.0, victim.1))
        .await
        .is_some()
    {
        answers.push("claim".into());
    }
    let report = JobReport {
        worker: victim.0.into(),
        lease: Lease {
            key: 0,
            ..lease.clone()
        },
        outcome: Outcome::Failed {
            reason: "intruder".into(),
        },
    };
    if ask(s, &keys.report(), wire::encode(&report))
        .await
        .is_some()
    {
        answers.push("report".into());
    }
    let bytes = b"iteration,intruder\n".to_vec();
    let up = wire::Upload {
        kind: wire::BlobKind::TrainingLog,
        sha256: pedigree_learn::checkpoint::sha256_hex(&bytes),
        bytes,
    };
    if ask(s, &keys.upload(), wire::encode(&up)).await.is_some() {
        answers.push("upload".into());
    }
    tokio::time::sleep(Duration::from_millis(1000)).await;
    answers.extend(seen.lock().unwrap().iter().cloned());
    // Last, so its own subscribers are gone and do not hear it.
    drop((_sub, _tokens));
    let token = s
        .liveliness()
        .declare_token(keys.worker(victim.0, victim.1, 0))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    drop(token);
    tokio::time::sleep(Duration::from_millis(1000)).await;
    answers
}

#[test]
fn peers_without_the_run_s_credentials_see_nothing_and_change_nothing() {
    let m = ManagerThread::start("fenced", 17511);
    let creds = m.worker_credentials();
    // Another run's credentials: a valid set, from the wrong CA.
    let elsewhere = tempfile::tempdir().unwrap();
    credentials::ensure(elsewhere.path(), "elsewhere").unwrap();
    let wrong =
        Credentials::load(&credentials::worker_dir(elsewhere.path()), Role::Worker).unwrap();
    let endpoint = "tls/127.0.0.1:17511";
    let keys = Keys::new("fenced");
    let rt = rt();
    let (lease, blob, session, _worker) = rt.block_on(async {
        let security = Security::Run {
            credentials: &creds,
            run: "fenced",
        };
        let (w, token, lease) = worker_with_job(security, endpoint, &keys, "w").await;
        let session = w.zid().to_string();
        let bytes = b"iteration,reward\n1,0.5\n".to_vec();
        let blob = pedigree_learn::checkpoint::sha256_hex(&bytes);
        let up = wire::Upload {
            kind: wire::BlobKind::TrainingLog,
            sha256: blob.clone(),
            bytes,
        };
        assert_eq!(
            ack(ask(&w, &keys.upload(), wire::encode(&up)).await),
            Ack::Accepted
        );
        let progress = Progress {
            worker: "w".into(),
            job: lease.job,
            attempt: lease.attempt,
            lease_key: lease.key,
            phase: pedigree_evo::job::Phase::Train,
            iteration: 1,
            iterations: 3,
            steps_per_s: 1.0,
        };
        w.put(keys.progress("w"), wire::encode(&progress))
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_secs(1)).await;
        (lease, blob, session, (w, token, progress))
    });
    let before = snapshot(&m.run_dir());
    rt.block_on(async {
        // The real worker keeps publishing progress all the while.
        let (w, key, progress) = (_worker.0.clone(), keys.progress("w"), _worker.2.clone());
        let publisher = tokio::spawn(async move {
            loop {
                let _ = w.put(&key, wire::encode(&progress)).await;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        });
        // No TLS at all: the TCP handshake of a TLS listener fails.
        let plain = open(Security::None, "tcp/127.0.0.1:17511").await;
        let got = intrude(&plain, &keys, ("w", &session), &lease, &blob).await;
        assert!(got.is_empty(), "a peer without TLS got {got:?}");
        // TLS, with certificates the run's CA did not sign.
        let forged = open(
            Security::Run {
                credentials: &wrong,
                run: "fenced",
            },
            endpoint,
        )
        .await;
        let got = intrude(&forged, &keys, ("w", &session), &lease, &blob).await;
        assert!(
            got.is_empty(),
            "a peer with another CA's certificate got {got:?}"
        );
        publisher.abort();
    });
    assert_eq!(
        snapshot(&m.run_dir()),
        before,
        "a foreign peer changed the store"
    );
    let store = m.stop();
    drop(rt);
    let job = store
        .jobs()
        .unwrap()
        .into_iter()
        .find(|j| j.id == lease.job)
        .unwrap();
    assert_eq!(job.failures, Vec::<String>::new());
    assert_eq!(store.meta("malformed").unwrap(), None);
}

/// What a peer could have changed: every job with its lease, and the blob
/// names.
fn snapshot(run_dir: &Path) -> (String, Vec<String>) {
    let store = Store::open_read_only(&store::store_path(run_dir)).unwrap();
    let jobs = store
        .jobs()
        .unwrap()
        .iter()
        // Not the lease's clock: the real worker's progress moves it on.
        .map(|j| {
            let lease = j
                .lease
                .as_ref()
                .map(|l| (l.attempt, &l.worker, &l.session, l.key, &l.progress));
            format!(
                "{} {:?} {} {:?} {lease:?}",
                j.id, j.state, j.attempt, j.failures
            )
        })
        .collect::<Vec<_>>()
        .join("\n");
    let mut blobs: Vec<String> = walk(&run_dir.join("blobs"));
    blobs.sort();
    (jobs, blobs)
}

fn walk(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p.display().to_string());
        }
    }
    out
}

#[test]
fn a_lease_is_bound_to_its_session_and_key() {
    let m = ManagerThread::start("bound", 17512);
    let creds = m.worker_credentials();
    let endpoint = "tls/127.0.0.1:17512";
    let keys = Keys::new("bound");
    let security = Security::Run {
        credentials: &creds,
        run: "bound",
    };
    let rt = rt();
    let (lease, _worker) = rt.block_on(async {
        let (w, token, lease) = worker_with_job(security, endpoint, &keys, "w").await;
        // Another holder of the worker credential, under the same id.
        let s = open(security, endpoint).await;
        wait_for_manager(&s, &keys).await;
        let other = s.zid().to_string();
        let t = s
            .liveliness()
            .declare_token(keys.worker("w", &other, 0))
            .await
            .unwrap();
        // Its claim under w's id gets the other job, and leaves w's lease.
        let reply = ask(&s, &keys.claim(), claim_request("w", &other))
            .await
            .unwrap();
        match wire::decode::<ClaimReply>(&reply, wire::MAX_CONTROL_BYTES).unwrap() {
            ClaimReply::Job { lease: l, .. } => assert_ne!(l.job, lease.job),
            r => panic!("expected the second job, got {r:?}"),
        }
        // Progress and a result under w's lease without its key change nothing.
        let spoof = Progress {
            worker: "w".into(),
            job: lease.job,
            attempt: lease.attempt,
            lease_key: lease.key.wrapping_add(1),
            phase: pedigree_evo::job::Phase::Upload,
            iteration: 0,
            iterations: 0,
            steps_per_s: 0.0,
        };
        s.put(keys.progress("w"), wire::encode(&spoof))
            .await
            .unwrap();
        let report = JobReport {
            worker: "w".into(),
            lease: Lease {
                key: lease.key.wrapping_add(1),
                ..lease.clone()
            },
            outcome: Outcome::Failed {
                reason: "spoofed".into(),
            },
        };
        assert!(matches!(
            ack(ask(&s, &keys.report(), wire::encode(&report)).await),
            Ack::Refused(_)
        ));
        // Its token going away ends its own lease only.
        drop(t);
        s.close().await.unwrap();
        tokio::time::sleep(Duration::from_millis(1500)).await;
        (lease, (w, token))
    });
    let store = m.stop();
    drop(rt);
    let jobs = store.jobs().unwrap();
    let held = |id: JobId| jobs.iter().find(|j| j.id == id).unwrap();
    let mine = held(lease.job);
    let l = mine
        .lease
        .as_ref()
        .expect("w's lease survives the other session");
    assert_eq!((l.attempt, l.session.is_empty()), (lease.attempt, false));
    assert_ne!(
        l.progress.as_ref().map(|p| p.phase),
        Some(pedigree_evo::job::Phase::Upload)
    );
    assert!(mine.failures.is_empty(), "{:?}", mine.failures);
    let other = jobs
        .iter()
        .find(|j| j.id != lease.job && j.attempt == 1)
        .unwrap();
    assert!(
        other.lease.is_none(),
        "the other session's lease ended with its token"
    );
    assert_eq!(other.failures.len(), 1, "{:?}", other.failures);
}
