use super::*;
use pedigree_evo::ids::{JobId, SpeciesId as S, TerrainId as T};
use pedigree_evo::job::{EvalSpec, TerrainRef};
use pedigree_proto::{BlendSchedule, BudgetConfig, TerrainKind};

fn eval_job() -> JobSpec {
    JobSpec::Evaluate(EvalSpec {
        species: Vec::new(),
        terrains: vec![TerrainRef {
            id: T(1),
            genome: TerrainGenome::new(TerrainKind::Flat, 0.0, 0),
        }],
        rungs: 1,
        envs_per_rung: 1,
        max_distance: 2.0,
        env_toml: String::new(),
        seed: 0,
        stochastic: false,
        along: Default::default(),
    })
}

fn provenance() -> Provenance {
    Provenance {
        schedule: BlendSchedule::Constant { weight: 0.0 },
        budget: BudgetConfig::default(),
        iterations: 1,
        env_steps: 1,
        train_s: 1.0,
        eval_s: 0.0,
        worker: "w".into(),
        log: None,
        along: Vec::new(),
    }
}

/// A store with one terrain and `n` gen-0 species (one job each).
fn store_with(n: usize) -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Store::open(&dir.path().join("p.db")).unwrap();
    s.insert_terrain(
        &TerrainGenome::new(TerrainKind::Flat, 0.0, 0),
        None,
        TerrainStatus::Active,
        0,
    )
    .unwrap();
    for _ in 0..n {
        let job = s.insert_job(&eval_job()).unwrap();
        let (j, a, _, _) = s.grant_next("w", "w-session", |_| true).unwrap().unwrap();
        assert_eq!(j, job);
        s.complete_train(
            job,
            a,
            "w",
            &NewSpecies {
                generation: 0,
                blob: "b".into(),
                niche: vec![T(1)],
                provenance: provenance(),
                parents: Vec::new(),
            },
            &[],
        )
        .unwrap()
        .unwrap();
    }
    (dir, s)
}

#[test]
fn no_cycle_can_be_inserted() {
    let (_d, s) = store_with(2);
    // An edge from the younger to the older species would close a
    // cycle once the older one has the younger as an ancestor.
    let err = s
        .conn
        .execute(
            "INSERT INTO edges (parent, child, schedule, terrains) VALUES (2, 1, '{}', '[]')",
            [],
        )
        .unwrap_err();
    assert!(err.to_string().contains("CHECK"), "{err}");
    s.conn
        .execute(
            "INSERT INTO edges (parent, child, schedule, terrains) VALUES (1, 2, '{}', '[]')",
            [],
        )
        .unwrap();
}

#[test]
fn parents_must_exist() {
    let (_d, mut s) = store_with(1);
    let job = s.insert_job(&eval_job()).unwrap();
    let (_, a, _, _) = s.grant_next("w", "w-session", |_| true).unwrap().unwrap();
    let err = s
        .complete_train(
            job,
            a,
            "w",
            &NewSpecies {
                generation: 1,
                blob: "b".into(),
                niche: vec![T(1)],
                provenance: provenance(),
                parents: vec![(S(1), vec![T(1)]), (S(9), vec![T(1)])],
            },
            &[],
        )
        .unwrap_err();
    assert!(format!("{err:#}").contains("9"), "{err:#}");
    // All or nothing: no species, the job still leased.
    assert_eq!(s.species().unwrap().len(), 1);
    assert_eq!(s.jobs().unwrap().last().unwrap().state, JobState::Leased);
}

#[test]
fn one_species_per_job_and_unique_names() {
    let (_d, s) = store_with(1);
    let err = s
        .conn
        .execute(
            "INSERT INTO species (name, generation, blob, niche, provenance, job, created_at) VALUES ('s9', 0, 'b', '[]', '{}', 1, 0)",
            [],
        )
        .unwrap_err();
    assert!(err.to_string().contains("UNIQUE"), "{err}");
    let job = s.conn.execute("INSERT INTO jobs (kind, spec, state, created_at) VALUES ('evaluate', '{}', 'queued', 0)", []).unwrap();
    assert_eq!(job, 1);
    let err = s
        .conn
        .execute(
            "INSERT INTO species (name, generation, blob, niche, provenance, job, created_at) VALUES ('s1', 0, 'b', '[]', '{}', 2, 0)",
            [],
        )
        .unwrap_err();
    assert!(err.to_string().contains("UNIQUE"), "{err}");
}

#[test]
fn a_schema_1_store_keeps_its_scores_as_exact_intervals() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("old.db");
    {
        let c = Connection::open(&path).unwrap();
        c.execute_batch(MIGRATIONS[0]).unwrap();
        c.execute_batch(
            "INSERT INTO terrains (id, genome, label, status, generation, created_at)
               VALUES (1, '{}', 'flat:0', 'active', 0, 0);
             INSERT INTO jobs (id, kind, spec, state, created_at) VALUES (1, 'evaluate', '{}', 'done', 0);
             INSERT INTO species (id, name, generation, blob, niche, provenance, job, created_at)
               VALUES (1, 's1', 0, 'x', '[]', '{}', 1, 0);
             INSERT INTO evaluations (species, terrain, score, treats_per_episode, episodes, job, created_at)
               VALUES (1, 1, 1.5, 0.25, 16, 1, 0);
             PRAGMA user_version = 1;",
        )
        .unwrap();
    }
    let s = Store::open(&path).unwrap();
    assert_eq!(s.schema_version().unwrap(), SCHEMA_VERSION);
    let e = &s.evaluations().unwrap()[0];
    assert_eq!((e.score, e.treats_per_episode, e.episodes), (1.5, 0.25, 16));
    assert_eq!(e.interval, ScoreInterval::exact(1.5));
    assert_eq!(e.sampled, None);
}

#[test]
fn a_score_keeps_its_interval_censoring_and_sampled_twin() {
    let (_d, mut s) = store_with(1);
    let job = s.insert_job(&eval_job()).unwrap();
    let (_, a, _, _) = s.grant_next("w", "w-session", |_| true).unwrap().unwrap();
    let top = ScoreInterval {
        d_star: 20.0,
        lo: 18.5,
        hi: 20.0,
        censored: Censoring::Above,
    };
    let sampled = ScoreInterval {
        d_star: 12.0,
        lo: 10.0,
        hi: 13.5,
        censored: Censoring::None,
    };
    let score = Score {
        species: S(1),
        terrain: T(1),
        score: top,
        sampled: Some(sampled),
        treats_per_episode: 1.5,
        episodes: 80,
    };
    assert!(s.complete_eval(job, a, "w", &[score]).unwrap());
    let e = &s.evaluations().unwrap()[0];
    assert_eq!((e.score, e.interval, e.sampled), (20.0, top, Some(sampled)));
}

#[test]
fn scores_need_a_species_and_a_terrain() {
    let (_d, mut s) = store_with(1);
    let job = s.insert_job(&eval_job()).unwrap();
    let (_, a, _, _) = s.grant_next("w", "w-session", |_| true).unwrap().unwrap();
    let score = |species, terrain| Score {
        species: S(species),
        terrain: T(terrain),
        score: ScoreInterval::exact(1.0),
        sampled: None,
        treats_per_episode: 0.0,
        episodes: 1,
    };
    assert!(s.complete_eval(job, a, "w", &[score(1, 7)]).is_err());
    assert!(s.complete_eval(job, a, "w", &[score(5, 1)]).is_err());
    assert!(s.evaluations().unwrap().is_empty());
    let mut nan = score(1, 1);
    nan.score.d_star = f64::NAN;
    assert!(s.complete_eval(job, a, "w", &[nan]).is_err());
    let mut backwards = score(1, 1);
    backwards.score.lo = 2.0;
    assert!(s.complete_eval(job, a, "w", &[backwards]).is_err());
    assert!(s.complete_eval(job, a, "w", &[score(1, 1)]).unwrap());
    assert_eq!(s.evaluations().unwrap().len(), 1);
}

#[test]
fn results_are_fenced_by_the_lease_attempt() {
    let (_d, mut s) = store_with(0);
    let job = s.insert_job(&eval_job()).unwrap();
    let (_, a1, k1, _) = s.grant_next("w1", "w1-session", |_| true).unwrap().unwrap();
    assert_eq!(a1, 1);
    // w1 freezes; its lease is released and w2 gets attempt 2.
    assert_eq!(
        s.fail_attempt(job, a1, "no progress", 3).unwrap(),
        Some(JobState::Queued)
    );
    let (_, a2, k2, _) = s.grant_next("w2", "w2-session", |_| true).unwrap().unwrap();
    assert_eq!(a2, 2);
    // w1 comes back with its stale result: refused.
    assert!(matches!(
        s.fence(job, a1, "w1", k1).unwrap(),
        Fence::Refused(_)
    ));
    assert!(s.complete_eval(job, a1, "w1", &[]).is_err());
    // The right attempt without the lease's key: refused.
    assert!(matches!(
        s.fence(job, a2, "w2", k2.wrapping_add(1)).unwrap(),
        Fence::Refused(why) if why.contains("key")
    ));
    // w2's result counts once; its duplicate is acknowledged, not counted.
    assert_eq!(s.fence(job, a2, "w2", k2).unwrap(), Fence::Current);
    assert!(s.complete_eval(job, a2, "w2", &[]).unwrap());
    assert_eq!(s.fence(job, a2, "w2", k2).unwrap(), Fence::AlreadyCounted);
    assert!(!s.complete_eval(job, a2, "w2", &[]).unwrap());
    // A failure report for a done job changes nothing.
    assert_eq!(s.fail_attempt(job, a2, "late", 3).unwrap(), None);
    assert_eq!(s.jobs().unwrap()[0].state, JobState::Done);
    assert!(matches!(
        s.fence(JobId(99), 1, "w2", 0).unwrap(),
        Fence::Refused(_)
    ));
}

#[test]
fn a_job_failing_max_attempts_times_is_failed_with_its_reasons() {
    let (_d, mut s) = store_with(0);
    let job = s.insert_job(&eval_job()).unwrap();
    for i in 1..=2 {
        let (_, a, _, _) = s.grant_next("w", "w-session", |_| true).unwrap().unwrap();
        assert_eq!(a, i);
        s.fail_attempt(job, a, &format!("boom {i}"), 2).unwrap();
    }
    let j = &s.jobs().unwrap()[0];
    assert_eq!(j.state, JobState::Failed);
    assert_eq!(j.failures, vec!["attempt 1: boom 1", "attempt 2: boom 2"]);
    assert!(s.grant_next("w", "w-session", |_| true).unwrap().is_none());
}

#[test]
fn a_newer_schema_is_refused_and_reopening_keeps_everything() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.db");
    {
        let mut s = Store::open(&path).unwrap();
        s.set_meta("name", "x").unwrap();
    }
    let s = Store::open(&path).unwrap();
    assert_eq!(s.meta("name").unwrap().as_deref(), Some("x"));
    s.conn
        .pragma_update(None, "user_version", SCHEMA_VERSION + 1)
        .unwrap();
    drop(s);
    let err = Store::open(&path).err().unwrap();
    assert!(format!("{err:#}").contains("newer"), "{err:#}");
    let err = Store::open_read_only(&dir.path().join("missing.db"))
        .err()
        .unwrap();
    assert!(format!("{err:#}").contains("missing.db"), "{err:#}");
}
