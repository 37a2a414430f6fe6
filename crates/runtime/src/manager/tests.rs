//! The manager's lease, fencing and retry rules, driven directly with a
//! manual clock: no processes, no zenoh, milliseconds.
use super::*;
use crate::store::ManualClock;
use crate::wire::{ClaimReply, ClaimRequest, JobReport, Outcome};

/// The smallest evolution, with a short lease and two attempts a job.
fn config() -> EvolveConfig {
    let text = format!(
        "{}\n[jobs]\nlease_s = 60\nmax_attempts = 2\n",
        pedigree_evo::config::MINIMAL
    );
    EvolveConfig::from_toml_str(&text, Path::new("unit.toml")).unwrap()
}

struct Fixture {
    _dir: tempfile::TempDir,
    clock: Arc<ManualClock>,
    m: Manager,
}

fn fixture() -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config();
    let clock = Arc::new(ManualClock::new(1_000_000.0));
    let m =
        Manager::open_with_clock(RunDefinition::evolution(cfg), dir.path(), clock.clone()).unwrap();
    Fixture {
        _dir: dir,
        clock,
        m,
    }
}

/// Each worker name has one session, `<name>-session`.
fn claim(m: &mut Manager, worker: &str) -> Lease {
    claim_in(m, worker, &format!("{worker}-session"))
}

fn claim_in(m: &mut Manager, worker: &str, session: &str) -> Lease {
    let reply = m
        .claim(&ClaimRequest {
            worker: worker.into(),
            host: "test".into(),
            session: session.into(),
            resources: Default::default(),
        })
        .unwrap();
    match reply {
        ClaimReply::Job { lease, .. } => lease,
        other => panic!("{worker} got no job: {other:?}"),
    }
}

fn progress(m: &mut Manager, worker: &str, lease: &Lease) {
    m.progress(&Progress {
        worker: worker.into(),
        job: lease.job,
        attempt: lease.attempt,
        lease_key: lease.key,
        phase: pedigree_evo::job::Phase::Train,
        iteration: 1,
        iterations: 3,
        steps_per_s: 100.0,
    })
    .unwrap();
}

fn failed(worker: &str, lease: &Lease) -> JobReport {
    JobReport {
        worker: worker.into(),
        lease: lease.clone(),
        outcome: Outcome::Failed {
            reason: format!("{worker} broke"),
        },
    }
}

fn job(m: &Manager, id: JobId) -> Job {
    m.store
        .jobs()
        .unwrap()
        .into_iter()
        .find(|j| j.id == id)
        .unwrap()
}

#[test]
fn a_lease_without_progress_expires_and_the_job_goes_to_the_next_worker() {
    let Fixture { clock, mut m, .. } = fixture();
    let first = claim(&mut m, "w1");
    assert_eq!(first.attempt, 1);
    clock.advance(59.0);
    m.tick().unwrap();
    assert_eq!(job(&m, first.job).state, JobState::Leased, "not yet");
    clock.advance(2.0);
    m.tick().unwrap();
    assert_eq!(job(&m, first.job).state, JobState::Queued);
    let second = claim(&mut m, "w2");
    assert_eq!((second.job, second.attempt), (first.job, 2));
}

#[test]
fn a_manager_that_did_not_run_does_not_fail_the_leases_it_did_not_watch() {
    let Fixture { clock, mut m, .. } = fixture();
    let lease = claim(&mut m, "w1");
    // Frozen for 61 s (SIGSTOP, a suspended host): no progress was looked
    // at, so none is missed.
    clock.advance(61.0);
    m.tick_after(61.0).unwrap();
    assert_eq!(job(&m, lease.job).state, JobState::Leased);
    let events = m.store.events().unwrap();
    assert!(
        events
            .iter()
            .any(|(_, e)| e.contains("did not run for 61.0 s")),
        "{events:#?}"
    );
    // Running again and still no progress: the lease expires as ever.
    clock.advance(61.0);
    m.tick_after(0.0).unwrap();
    let j = job(&m, lease.job);
    assert_eq!(j.state, JobState::Queued);
    assert_eq!(j.failures, ["attempt 1: no progress for 60 s"]);
}

#[test]
fn progress_keeps_a_lease_alive() {
    let Fixture { clock, mut m, .. } = fixture();
    let lease = claim(&mut m, "w1");
    for _ in 0..5 {
        clock.advance(50.0);
        progress(&mut m, "w1", &lease);
        m.tick().unwrap();
    }
    assert_eq!(job(&m, lease.job).state, JobState::Leased);
    assert_eq!(job(&m, lease.job).attempt, 1);
}

#[test]
fn a_late_result_of_an_expired_lease_is_fenced_off() {
    let Fixture { clock, mut m, .. } = fixture();
    let old = claim(&mut m, "w1");
    clock.advance(61.0);
    m.tick().unwrap();
    let new = claim(&mut m, "w2");
    assert_eq!(new.job, old.job);
    let ack = m.report(&failed("w1", &old)).unwrap();
    assert!(matches!(ack, Ack::Refused(_)), "{ack:?}");
    // The current holder's lease is untouched by the stale report, and
    // only the expiry counts as a failed attempt.
    let j = job(&m, new.job);
    assert_eq!((j.state, j.attempt), (JobState::Leased, 2));
    assert_eq!(j.failures, ["attempt 1: no progress for 60 s"]);
}

#[test]
fn a_job_is_retried_until_max_attempts_then_failed_with_every_reason() {
    let Fixture { mut m, .. } = fixture();
    let a1 = claim(&mut m, "w1");
    assert_eq!(m.report(&failed("w1", &a1)).unwrap(), Ack::Accepted);
    assert_eq!(job(&m, a1.job).state, JobState::Queued, "one retry left");
    let a2 = claim(&mut m, "w2");
    assert_eq!((a2.job, a2.attempt), (a1.job, 2));
    assert_eq!(m.report(&failed("w2", &a2)).unwrap(), Ack::Accepted);
    let j = job(&m, a1.job);
    assert_eq!(j.state, JobState::Failed);
    assert_eq!(j.failures.len(), 2, "{:?}", j.failures);
    assert!(j.failures.iter().any(|f| f.contains("w1 broke")));
    assert!(j.failures.iter().any(|f| f.contains("w2 broke")));
    // A report for a job that failed for good is refused, not counted.
    let ack = m.report(&failed("w2", &a2)).unwrap();
    assert!(
        matches!(&ack, Ack::Refused(why) if why.contains("failed for good")),
        "{ack:?}"
    );
    assert_eq!(job(&m, a1.job).failures.len(), 2);
}

#[test]
fn a_worker_that_goes_away_or_asks_again_gives_its_lease_back() {
    let Fixture { mut m, .. } = fixture();
    let held = claim(&mut m, "w1");
    m.worker_down("w1", "w1-session", "0").unwrap();
    let j = job(&m, held.job);
    assert_eq!((j.state, j.failures.len()), (JobState::Queued, 1), "{j:?}");
    // Restarted, w1 asks for work: the lease it held before is not its
    // any more (each release counts as a failed attempt).
    let again = claim(&mut m, "w1");
    let fresh = claim(&mut m, "w1");
    let j = job(&m, again.job);
    assert_ne!(j.state, JobState::Leased);
    assert!(
        j.failures
            .last()
            .is_some_and(|f| f.contains("asked for a new job")),
        "{:?}",
        j.failures
    );
    assert_eq!(job(&m, fresh.job).state, JobState::Leased);
}

#[test]
fn leases_of_unseen_workers_outlive_the_start_up_grace_then_go_back_uncounted() {
    let Fixture { clock, mut m, .. } = fixture();
    let lease = claim(&mut m, "w1");
    // As if the manager restarted: w1 is not (yet) known alive.
    m.alive.clear();
    clock.advance(4.0);
    m.tick().unwrap();
    assert_eq!(job(&m, lease.job).state, JobState::Leased, "in grace");
    clock.advance(2.0);
    progress(&mut m, "w1", &lease);
    m.alive.clear();
    m.tick().unwrap();
    // Given back, not held against the job: what became of it while no
    // manager was up is unknown.
    let j = job(&m, lease.job);
    assert_eq!(j.state, JobState::Queued, "grace over");
    assert!(
        j.failures.is_empty(),
        "counted as a failure: {:?}",
        j.failures
    );
    let events = m.store.events().unwrap();
    assert!(
        events
            .iter()
            .any(|(_, e)| e.contains("not counted as a failed attempt")),
        "{events:#?}"
    );
    // The next lease of the job is its second attempt all the same.
    let next = claim(&mut m, "w2");
    assert_eq!((next.job, next.attempt), (lease.job, 2));
}

#[test]
fn a_worker_that_reopens_its_zenoh_session_keeps_its_lease_until_its_last_token_goes() {
    let Fixture { mut m, .. } = fixture();
    m.worker_up("w1", "s1", "0");
    let held = claim_in(&mut m, "w1", "s1");
    // The next incarnation's token is up before the last one's goes.
    m.worker_up("w1", "s1", "1");
    m.worker_down("w1", "s1", "0").unwrap();
    assert_eq!(job(&m, held.job).state, JobState::Leased);
    // A token seen twice is still one token.
    m.worker_up("w1", "s1", "1");
    m.worker_down("w1", "s1", "1").unwrap();
    assert_eq!(job(&m, held.job).state, JobState::Queued);
}

#[test]
fn another_session_under_the_same_id_or_a_wrong_key_cannot_touch_a_lease() {
    let Fixture { clock, mut m, .. } = fixture();
    m.worker_up("w1", "real", "0");
    let held = claim_in(&mut m, "w1", "real");
    // A second session claims under w1's id: it gets the next job, w1
    // keeps its own.
    m.worker_up("w1", "other", "0");
    let next = claim_in(&mut m, "w1", "other");
    assert_ne!(next.job, held.job);
    assert_eq!(job(&m, held.job).state, JobState::Leased);
    // Its token going away ends its lease only.
    m.worker_down("w1", "other", "0").unwrap();
    assert_eq!(job(&m, held.job).state, JobState::Leased);
    assert_eq!(job(&m, next.job).state, JobState::Queued);
    // Progress without the key does not keep the lease alive; a result
    // without it is refused and not counted.
    let forged = Lease {
        key: held.key ^ 0x5555,
        ..held.clone()
    };
    let ack = m.report(&failed("w1", &forged)).unwrap();
    assert!(
        matches!(&ack, Ack::Refused(why) if why.contains("key")),
        "{ack:?}"
    );
    for _ in 0..2 {
        clock.advance(40.0);
        progress(&mut m, "w1", &forged);
        m.tick().unwrap();
    }
    let j = job(&m, held.job);
    assert_eq!(
        j.state,
        JobState::Queued,
        "expired: the forged progress did not count"
    );
    assert_eq!(j.failures, ["attempt 1: no progress for 60 s"]);
}

#[test]
fn a_cuda_job_waits_for_a_worker_with_a_gpu_and_says_so_once() {
    let dir = tempfile::tempdir().unwrap();
    let text = format!(
        "{}\n[jobs]\nlease_s = 60\nlearner_device = \"cuda\"\n",
        pedigree_evo::config::MINIMAL
    );
    let cfg = EvolveConfig::from_toml_str(&text, Path::new("unit.toml")).unwrap();
    let clock = Arc::new(ManualClock::new(1_000_000.0));
    let mut m = Manager::open_with_clock(RunDefinition::evolution(cfg), dir.path(), clock).unwrap();
    let ask = |m: &mut Manager, worker: &str, cuda_devices: u32| {
        m.claim(&ClaimRequest {
            worker: worker.into(),
            host: "test".into(),
            session: format!("{worker}-session"),
            resources: crate::wire::Resources {
                cpus: 4,
                cuda_devices,
            },
        })
        .unwrap()
    };
    // Only training jobs are queued at the start: a CPU worker gets none.
    for _ in 0..3 {
        assert!(matches!(ask(&mut m, "cpu0", 0), ClaimReply::Wait { .. }));
    }
    let told: Vec<String> = m
        .store
        .events()
        .unwrap()
        .into_iter()
        .map(|(_, e)| e)
        .filter(|e| e.contains("needs a CUDA learner"))
        .collect();
    assert_eq!(told.len(), 1, "{told:?}");
    assert!(
        told[0].contains("cpu0") && told[0].contains("0 CUDA devices"),
        "{told:?}"
    );
    match ask(&mut m, "gpu0", 1) {
        ClaimReply::Job { spec, .. } => {
            assert!(spec.needs_gpu());
            let JobSpec::Train { train, .. } = *spec else {
                panic!("a training job")
            };
            assert_eq!(train.learner_device.on(1), Some("cuda"));
        }
        other => panic!("the GPU worker got no job: {other:?}"),
    }
}

#[test]
fn learner_devices_map_to_what_a_worker_has() {
    use pedigree_evo::config::LearnerDevice::*;
    assert_eq!(Cpu.on(2), Some("cpu"));
    assert_eq!(Auto.on(0), Some("cpu"));
    assert_eq!(Auto.on(1), Some("cuda"));
    assert_eq!(Cuda.on(1), Some("cuda"));
    assert_eq!(Cuda.on(0), None);
}

/// The manager's view (jobs, species, scores) against a fresh read of
/// its store.
fn assert_view_is_the_store(m: &Manager, when: &str) {
    assert_eq!(m.view.jobs, m.store.jobs().unwrap(), "after {when}");
    assert_eq!(m.view.species, m.store.species().unwrap(), "after {when}");
    let scores: ScoreMatrix = m
        .store
        .evaluations()
        .unwrap()
        .into_iter()
        .map(|e| ((e.species, e.terrain), e))
        .collect();
    assert_eq!(m.view.scores, scores, "after {when}");
}

#[test]
fn the_view_updated_job_by_job_matches_the_store() {
    let Fixture { clock, mut m, .. } = fixture();
    let same = assert_view_is_the_store;
    same(&m, "opening");
    let a = claim(&mut m, "w1");
    same(&m, "a claim");
    progress(&mut m, "w1", &a);
    same(&m, "progress");
    m.report(&failed("w1", &a)).unwrap();
    same(&m, "a failure");
    let b = claim(&mut m, "w2");
    let given_back = JobReport {
        worker: "w2".into(),
        lease: b.clone(),
        outcome: Outcome::Abandoned {
            reason: "stopped".into(),
        },
    };
    m.report(&given_back).unwrap();
    same(&m, "a job given back");
    let c = claim(&mut m, "w3");
    m.worker_down("w3", "w3-session", "0").unwrap();
    same(&m, "a worker gone");
    let _d = claim(&mut m, "w4");
    clock.advance(61.0);
    m.tick().unwrap();
    same(&m, "a lease expired");
    assert_ne!(job(&m, c.job).state, JobState::Leased);
}

#[test]
fn the_view_grown_result_by_result_matches_the_store() {
    // The run folder is kept: the blobs go into it.
    let Fixture {
        _dir: _kept, mut m, ..
    } = fixture();
    let leases = [claim(&mut m, "w5"), claim(&mut m, "w6")];
    // The two specialists' products join the pedigree, one at a time.
    for (lease, worker) in leases.into_iter().zip(["w5", "w6"]) {
        let JobSpec::Train { eval, .. } = job(&m, lease.job).spec else {
            panic!("a specialist job first");
        };
        let blob = m
            .blobs
            .put(format!("weights of {worker}").as_bytes())
            .unwrap();
        let scores = eval
            .terrains
            .iter()
            .map(|t| job::Score {
                species: SpeciesId::PRODUCT,
                terrain: t.id,
                score: pedigree_proto::ScoreInterval::exact(2.0),
                sampled: None,
                treats_per_episode: 1.0,
                episodes: 4,
            })
            .collect();
        let trained = JobReport {
            worker: worker.into(),
            lease,
            outcome: Outcome::Trained {
                blob,
                iterations: 3,
                env_steps: 100,
                train_s: 1.0,
                eval_s: 0.0,
                log: None,
                scores,
                along: Vec::new(),
            },
        };
        assert_eq!(m.report(&trained).unwrap(), Ack::Accepted);
        assert_view_is_the_store(&m, &format!("{worker}'s product"));
    }
    assert_eq!(m.view.species.len(), 2);
    assert_eq!(m.view.scores.len(), 4);
}
