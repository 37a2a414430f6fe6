//! A process killed at every step of iceoryx2's service life in turn (not
//! at a moment a timer happens to hit), then the reaper: nothing of the
//! job may be left, and the job's names must be usable again.
//!
//! Each step runs in child processes of this test binary, in an
//! iceoryx2 domain of their own (a `config/iceoryx2.toml` in their working
//! directory gives them their own root folder and shared-memory prefix),
//! so the kills cannot touch other tests' services. The kill comes from
//! `kill_at.c`, preloaded: SIGKILL just before the child's Nth change to
//! iceoryx2's files or shared memory.

use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::time::Duration;

use super::*;

/// Which part a child plays (`PEDIGREE_REAP_ROLE`).
const ROLE: &str = "PEDIGREE_REAP_ROLE";
/// The job its services belong to.
const JOB: &str = "PEDIGREE_REAP_JOB";

fn attributes() -> JobAttributes {
    JobAttributes {
        layout_hash: 0x1234,
        obs_dim: 4,
        action_dim: 2,
        learner_pid: std::process::id(),
        config: "job.toml".into(),
        dir: "runs/reap".into(),
    }
}

/// What a job's processes do with its services, all in one process:
/// create the obs stream as a learner, open labels, metrics and an action
/// stream as experts and sims do, make every kind of port, then drop it
/// all (unless `die` says to die with everything open, as a SIGKILLed
/// process would).
fn play(job: &str, die: bool) -> Result<()> {
    let node = node("reap-actor")?;
    clean_dead_nodes();
    let obs = ObsService::create(&node, job, attributes())?;
    let publisher = obs.publisher(64)?;
    let subscriber = obs.subscriber()?;
    let notifier = obs.notifier()?;
    let listener = obs.listener()?;
    let labels = LabelService::open(&node, job)?;
    let label_listener = super::listener(&labels.event, "labels")?;
    let metrics = metrics_service(&node, job)?;
    let actions = ActionService::open(&node, job, 0, std::process::id())?;
    let action_notifier = super::notifier(&actions.event, "actions")?;
    if die {
        // SAFETY: raising a signal in our own process.
        unsafe { libc::raise(libc::SIGKILL) };
    }
    drop((action_notifier, actions, metrics, label_listener, labels));
    drop((listener, notifier, subscriber, publisher, obs, node));
    Ok(())
}

/// The reaper's side: what dead-node clean-up alone leaves, then
/// `reap_job_services`, then the names used again; last, it dies with
/// everything open, leaving the next step a dead owner to clean up.
/// Prints `left-by-cleanup: …` and `reaped: …` for the parent.
fn reap_and_reuse(job: &str) -> Result<()> {
    clean_dead_nodes();
    let left = job_services(job);
    println!("left-by-cleanup: {}", left.join(", "));
    let mut dead = 0;
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        dead += matches!(state, NodeState::Dead(_)) as usize;
        CallbackProgression::Continue
    });
    println!("dead-nodes-left: {dead}");
    let reaped = reap_job_services(job, Duration::ZERO)?;
    println!(
        "reaped: {}",
        reaped
            .orphans
            .iter()
            .map(|s| format!("orphan {s}"))
            .chain(reaped.half_made.iter().map(|s| format!("half-made {s}")))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let still = job_services(job);
    if !still.is_empty() {
        bail!("after reaping ({reaped:?}) job {job} still has {still:?}");
    }
    play(job, true).context("using the job's names again after reaping")
}

/// The child's entry point: a no-op unless this binary was started by
/// [`child`] with a role.
#[test]
#[ignore = "run by the kill test in a child process"]
fn reap_child() {
    let (Ok(role), Ok(job)) = (std::env::var(ROLE), std::env::var(JOB)) else {
        return;
    };
    let done = match role.as_str() {
        "victim" => play(&job, true),
        "actor" => play(&job, false),
        "reaper" => reap_and_reuse(&job),
        other => Err(anyhow!("unknown role {other}")),
    };
    if let Err(e) = done {
        eprintln!("reap child {role}: {e:#}");
        std::process::exit(3);
    }
}

/// One child of this test binary in the domain `dir`; returns its status
/// and stdout.
fn child(dir: &Path, role: &str, job: &str, env: &[(&str, String)]) -> (ExitStatus, String) {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args([
        "ipc::reap_tests::reap_child",
        "--exact",
        "--ignored",
        "--nocapture",
        "--test-threads=1",
    ])
    .current_dir(dir)
    .env(ROLE, role)
    .env(JOB, job)
    .env("IOX2_LOG_LEVEL", "Fatal");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().unwrap();
    (
        out.status,
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

/// Compiles the kill shim with the C compiler Rust links with.
fn shim(dir: &Path) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/ipc/kill_at.c");
    let so = dir.join("kill_at.so");
    let out = Command::new("cc")
        .args(["-shared", "-fPIC", "-O1", "-o"])
        .arg(&so)
        .arg(&src)
        .arg("-ldl")
        .output()
        .expect("the kill test needs `cc` (the C compiler Rust links with)");
    assert!(
        out.status.success(),
        "cc {}: {}",
        src.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    so
}

/// An iceoryx2 domain of its own under `dir`.
fn domain(dir: &Path) {
    std::fs::create_dir_all(dir.join("config")).unwrap();
    std::fs::write(
        dir.join("config/iceoryx2.toml"),
        format!(
            "[global]\nroot-path = \"{}/iceoryx2/\"\nprefix = \"iox2r{}_\"\n",
            dir.display(),
            std::process::id()
        ),
    )
    .unwrap();
}

/// Every `stride`-th step (`PEDIGREE_KILL_STRIDE`, default 3, so the test
/// stays under a minute; 1 tries them all).
fn stride() -> usize {
    std::env::var("PEDIGREE_KILL_STRIDE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3)
        .max(1)
}

#[test]
fn a_process_killed_at_any_iceoryx2_step_leaves_nothing_the_reaper_misses() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    domain(dir);
    let so = shim(dir).display().to_string();
    let job = "reap";
    let count_file = dir.join("changes");
    // The number of steps of one actor's life, after a victim's death.
    let (status, out) = child(dir, "victim", job, &[]);
    assert_eq!(status.signal(), Some(libc::SIGKILL), "victim: {out}");
    let (status, out) = child(
        dir,
        "actor",
        job,
        &[
            ("LD_PRELOAD", so.clone()),
            ("PEDIGREE_KILL_COUNT", count_file.display().to_string()),
        ],
    );
    assert!(status.success(), "actor: {out}");
    let steps: usize = std::fs::read_to_string(&count_file)
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(
        steps >= 20,
        "an actor's life changed iceoryx2's state only {steps} times: is the shim loaded?"
    );
    // A victim's state for the first actor to find; each reaper leaves
    // the next one.
    let (status, out) = child(dir, "victim", job, &[]);
    assert_eq!(status.signal(), Some(libc::SIGKILL), "victim: {out}");
    let (mut left_by_cleanup, mut reaped) = (Vec::new(), Vec::new());
    let mut dead_nodes_left = 0;
    // `PEDIGREE_KILL_FROM=N` starts at step N (to look at one step).
    let first = std::env::var("PEDIGREE_KILL_FROM")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let tried: Vec<usize> = (first..=steps).step_by(stride()).collect();
    for &n in &tried {
        let (status, out) = child(
            dir,
            "actor",
            job,
            &[
                ("LD_PRELOAD", so.clone()),
                ("PEDIGREE_KILL_AT", n.to_string()),
            ],
        );
        assert!(
            status.signal() == Some(libc::SIGKILL) || status.success(),
            "actor killed at step {n}: {status:?}: {out}"
        );
        let (status, out) = child(dir, "reaper", job, &[]);
        assert_eq!(
            status.signal(),
            Some(libc::SIGKILL),
            "reaper after a kill at step {n}: {out}"
        );
        let said = |prefix: &str| {
            out.lines()
                .find_map(|l| l.strip_prefix(prefix))
                .unwrap_or_default()
                .to_string()
        };
        dead_nodes_left = said("dead-nodes-left: ").parse().unwrap_or(0);
        for (prefix, list) in [
            ("left-by-cleanup: ", &mut left_by_cleanup),
            ("reaped: ", &mut reaped),
        ] {
            let what = said(prefix);
            if !what.is_empty() {
                list.push(format!("step {n}: {what}"));
            }
        }
    }
    // For the record (docs/process-graph.md): what dead-node clean-up
    // alone left, and what only the reaper removed.
    println!(
        "killed at {} of {steps} steps; dead-node clean-up alone left listed services after {} of them, the reaper removed services after {}; {dead_nodes_left} dead node(s) no clean-up could take at the end:\n{}\n{}",
        tried.len(),
        left_by_cleanup.len(),
        reaped.len(),
        left_by_cleanup.join("\n"),
        reaped.join("\n")
    );
}
