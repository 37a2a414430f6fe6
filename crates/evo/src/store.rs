//! The durable state of a run: `runs/<name>/pedigree.db`, SQLite in WAL
//! mode with `synchronous = FULL`, one writer (the manager). Species,
//! edges, terrains, evaluations, jobs and leases; every state change is one
//! transaction, so a killed manager restarts from a consistent store.
//! Readers (`pedigree status`, `tree`, the `evolve` display) open it
//! read-only.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_proto::{BlendSchedule, BudgetConfig, Censoring, ScoreInterval, TerrainGenome};
use rusqlite::{params, Connection, OpenFlags, OptionalExtension, Transaction};
use serde::{Deserialize, Serialize};

use crate::msg::{JobSpec, Progress, Score};

/// The schema this build writes. Older stores are migrated forward at open;
/// a newer one is refused.
pub const SCHEMA_VERSION: u32 = 2;

/// Where a store (and the manager over it) reads the time: every lease's
/// age and every timestamp it writes. Tests drive a [`ManualClock`].
pub trait Clock: Send + Sync + std::fmt::Debug {
    /// Seconds since the Unix epoch.
    fn now(&self) -> f64;
}

/// The system's clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> f64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0)
    }
}

/// A clock that moves only when told to.
#[derive(Debug, Default)]
pub struct ManualClock {
    t: std::sync::Mutex<f64>,
}

impl ManualClock {
    /// A clock standing at `t` s.
    pub fn new(t: f64) -> ManualClock {
        ManualClock {
            t: std::sync::Mutex::new(t),
        }
    }

    /// Moves the clock `s` seconds on.
    pub fn advance(&self, s: f64) {
        *self.t.lock().unwrap_or_else(|e| e.into_inner()) += s;
    }
}

impl Clock for ManualClock {
    fn now(&self) -> f64 {
        *self.t.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Migrations, the i-th taking schema i to i + 1.
const MIGRATIONS: &[&str] = &[
    r#"
CREATE TABLE meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE terrains (
    id          INTEGER PRIMARY KEY,
    genome      TEXT NOT NULL,
    label       TEXT NOT NULL,
    parent      INTEGER REFERENCES terrains(id),
    status      TEXT NOT NULL CHECK (status IN ('active', 'archived', 'candidate', 'rejected')),
    generation  INTEGER NOT NULL,
    novelty     REAL,
    admitted    INTEGER NOT NULL DEFAULT 0,
    mutated     INTEGER NOT NULL DEFAULT 0,
    created_at  REAL NOT NULL
);
CREATE TABLE jobs (
    id           INTEGER PRIMARY KEY,
    kind         TEXT NOT NULL CHECK (kind IN ('specialist', 'child', 'evaluate')),
    spec         TEXT NOT NULL,
    state        TEXT NOT NULL CHECK (state IN ('queued', 'leased', 'done', 'failed')),
    attempt      INTEGER NOT NULL DEFAULT 0,
    failures     TEXT NOT NULL DEFAULT '[]',
    done_attempt INTEGER,
    done_worker  TEXT,
    created_at   REAL NOT NULL,
    finished_at  REAL
);
CREATE TABLE species (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL UNIQUE,
    generation  INTEGER NOT NULL,
    blob        TEXT NOT NULL,
    niche       TEXT NOT NULL,
    provenance  TEXT NOT NULL,
    job         INTEGER NOT NULL UNIQUE REFERENCES jobs(id),
    created_at  REAL NOT NULL
);
CREATE TABLE edges (
    parent    INTEGER NOT NULL REFERENCES species(id),
    child     INTEGER NOT NULL REFERENCES species(id),
    schedule  TEXT NOT NULL,
    terrains  TEXT NOT NULL,
    PRIMARY KEY (parent, child),
    CHECK (parent < child)
);
CREATE TABLE evaluations (
    species            INTEGER NOT NULL REFERENCES species(id),
    terrain            INTEGER NOT NULL REFERENCES terrains(id),
    score              REAL NOT NULL,
    treats_per_episode REAL NOT NULL,
    episodes           INTEGER NOT NULL,
    job                INTEGER NOT NULL REFERENCES jobs(id),
    created_at         REAL NOT NULL,
    PRIMARY KEY (species, terrain)
);
CREATE TABLE leases (
    job          INTEGER PRIMARY KEY REFERENCES jobs(id),
    attempt      INTEGER NOT NULL,
    worker       TEXT NOT NULL,
    granted_at   REAL NOT NULL,
    last_seen    REAL NOT NULL,
    progress     TEXT
);
CREATE TABLE events (
    id    INTEGER PRIMARY KEY,
    at    REAL NOT NULL,
    text  TEXT NOT NULL
);
"#,
    // Scores became d* with a 95% interval (issue 14). Rows of schema 1 hold
    // the old median curriculum distance and no interval: they read back as
    // exact scores.
    r#"
ALTER TABLE evaluations ADD COLUMN lo REAL;
ALTER TABLE evaluations ADD COLUMN hi REAL;
ALTER TABLE evaluations ADD COLUMN censored TEXT NOT NULL DEFAULT 'none'
    CHECK (censored IN ('none', 'below', 'above'));
ALTER TABLE evaluations ADD COLUMN sampled TEXT;
"#,
];

/// A terrain's place in the pool.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerrainStatus {
    /// In the pool: species are trained and scored on it.
    Active,
    /// Pushed out by `max_active`; kept for novelty.
    Archived,
    /// A proposed mutant waiting for its minimal-criterion evaluation.
    Candidate,
    /// A mutant that failed the minimal criterion or lost on novelty.
    Rejected,
}

impl TerrainStatus {
    fn as_str(self) -> &'static str {
        match self {
            TerrainStatus::Active => "active",
            TerrainStatus::Archived => "archived",
            TerrainStatus::Candidate => "candidate",
            TerrainStatus::Rejected => "rejected",
        }
    }
    fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "active" => TerrainStatus::Active,
            "archived" => TerrainStatus::Archived,
            "candidate" => TerrainStatus::Candidate,
            "rejected" => TerrainStatus::Rejected,
            _ => bail!("unknown terrain status `{s}`"),
        })
    }
}

/// A terrain row.
#[derive(Debug, Clone, PartialEq)]
pub struct Terrain {
    /// Id.
    pub id: i64,
    /// Genome.
    pub genome: TerrainGenome,
    /// The terrain it mutated from.
    pub parent: Option<i64>,
    /// Pool status.
    pub status: TerrainStatus,
    /// Generation of the pedigree when it was created.
    pub generation: u32,
    /// Novelty at admission.
    pub novelty: Option<f64>,
    /// Admitted by the minimal criterion (counts for ANNECS).
    pub admitted: bool,
    /// Mutants of it have been proposed.
    pub mutated: bool,
    /// Creation time.
    pub created_at: f64,
}

/// Where a species came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The BC/RL blend it trained with (λ for `exp`).
    pub schedule: BlendSchedule,
    /// The job's budget.
    pub budget: BudgetConfig,
    /// Learner iterations done.
    pub iterations: u64,
    /// Env steps consumed.
    pub env_steps: u64,
    /// Training wall-clock seconds.
    pub train_s: f64,
    /// The worker that trained it.
    pub worker: String,
    /// sha256 of its training log blob (`metrics.csv`), when uploaded.
    #[serde(default)]
    pub log: Option<String>,
}

/// A species row.
#[derive(Debug, Clone, PartialEq)]
pub struct Species {
    /// Id.
    pub id: i64,
    /// Name (`s<id>`).
    pub name: String,
    /// Generation.
    pub generation: u32,
    /// sha256 of its checkpoint bundle in `blobs/`.
    pub blob: String,
    /// Terrain ids it trained on.
    pub niche: Vec<i64>,
    /// Training provenance.
    pub provenance: Provenance,
    /// The job that made it.
    pub job: i64,
    /// Creation time.
    pub created_at: f64,
}

/// An edge row.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    /// Parent species.
    pub parent: i64,
    /// Child species.
    pub child: i64,
    /// The child's blend schedule.
    pub schedule: BlendSchedule,
    /// Terrain ids this parent relabelled.
    pub terrains: Vec<i64>,
}

/// An evaluation row.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Species.
    pub species: i64,
    /// Terrain.
    pub terrain: i64,
    /// d\*, metres: `interval.d_star`, what niches, mastery and the minimal
    /// criterion compare.
    pub score: f64,
    /// d\* with its 95% interval.
    pub interval: ScoreInterval,
    /// d\* with sampled actions, when scored.
    pub sampled: Option<ScoreInterval>,
    /// Treats per episode.
    pub treats_per_episode: f64,
    /// Episodes.
    pub episodes: u64,
}

impl Evaluation {
    /// A row from its headline interval.
    pub fn new(species: i64, terrain: i64, interval: ScoreInterval) -> Evaluation {
        Evaluation {
            species,
            terrain,
            score: interval.d_star,
            interval,
            sampled: None,
            treats_per_episode: 0.0,
            episodes: 0,
        }
    }
}

/// A job's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobState {
    /// Waiting for a worker.
    Queued,
    /// Leased to a worker.
    Leased,
    /// Its result is in.
    Done,
    /// Failed `max_attempts` times.
    Failed,
}

impl JobState {
    fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Leased => "leased",
            JobState::Done => "done",
            JobState::Failed => "failed",
        }
    }
    fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "queued" => JobState::Queued,
            "leased" => JobState::Leased,
            "done" => JobState::Done,
            "failed" => JobState::Failed,
            _ => bail!("unknown job state `{s}`"),
        })
    }
}

/// A lease row.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaseRow {
    /// Attempt it fences.
    pub attempt: u32,
    /// Holder.
    pub worker: String,
    /// Grant time.
    pub granted_at: f64,
    /// Last progress (or grant) time.
    pub last_seen: f64,
    /// Last progress message.
    pub progress: Option<Progress>,
}

/// A job row.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// Id.
    pub id: i64,
    /// What it does.
    pub spec: JobSpec,
    /// State.
    pub state: JobState,
    /// Attempts granted so far.
    pub attempt: u32,
    /// Reasons of failed attempts.
    pub failures: Vec<String>,
    /// The attempt whose result was accepted.
    pub done_attempt: Option<u32>,
    /// Its worker.
    pub done_worker: Option<String>,
    /// Creation time.
    pub created_at: f64,
    /// Done or failed at.
    pub finished_at: Option<f64>,
    /// The current lease, when leased.
    pub lease: Option<LeaseRow>,
}

/// What a report's lease amounts to.
#[derive(Debug, Clone, PartialEq)]
pub enum Fence {
    /// The live lease: count the result.
    Current,
    /// The result of this attempt was already counted: acknowledge, do nothing.
    AlreadyCounted,
    /// Stale or foreign: refuse.
    Refused(String),
}

/// A species to insert with a train job's result.
#[derive(Debug, Clone)]
pub struct NewSpecies {
    /// Generation.
    pub generation: u32,
    /// Blob sha (already in `blobs/`).
    pub blob: String,
    /// Training terrain ids.
    pub niche: Vec<i64>,
    /// Provenance.
    pub provenance: Provenance,
    /// `(parent id, terrain ids it relabelled)`.
    pub parents: Vec<(i64, Vec<i64>)>,
}

/// The store.
pub struct Store {
    conn: Connection,
    path: PathBuf,
    clock: std::sync::Arc<dyn Clock>,
}

fn json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("serialising plain data")
}

fn unjson<T: for<'de> Deserialize<'de>>(s: &str, what: &str) -> Result<T> {
    serde_json::from_str(s).with_context(|| format!("store: bad {what} `{s}`"))
}

impl Store {
    /// Opens (creating and migrating) the store at `path` for writing.
    pub fn open(path: &Path) -> Result<Store> {
        Store::open_with_clock(path, std::sync::Arc::new(SystemClock))
    }

    /// Opens (or creates) the store at `path`, reading the time from `clock`.
    pub fn open_with_clock(path: &Path, clock: std::sync::Arc<dyn Clock>) -> Result<Store> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
        }
        let conn = Connection::open(path).with_context(|| format!("opening {}", path.display()))?;
        conn.busy_timeout(std::time::Duration::from_secs(10))?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", true)?;
        let mut store = Store {
            conn,
            path: path.to_path_buf(),
            clock,
        };
        store.migrate()?;
        Ok(store)
    }

    /// Opens an existing store read-only (for status displays).
    pub fn open_read_only(path: &Path) -> Result<Store> {
        if !path.exists() {
            bail!("{}: no such store (has the run started?)", path.display());
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .with_context(|| format!("opening {}", path.display()))?;
        conn.busy_timeout(std::time::Duration::from_secs(10))?;
        let store = Store {
            conn,
            path: path.to_path_buf(),
            clock: std::sync::Arc::new(SystemClock),
        };
        let v = store.schema_version()?;
        if v != SCHEMA_VERSION {
            bail!(
                "{}: schema version {v}, this build reads {SCHEMA_VERSION}",
                path.display()
            );
        }
        Ok(store)
    }

    /// The time by this store's clock, s since the Unix epoch.
    pub fn now(&self) -> f64 {
        self.clock.now()
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn schema_version(&self) -> Result<u32> {
        Ok(self
            .conn
            .pragma_query_value(None, "user_version", |r| r.get::<_, u32>(0))?)
    }

    fn migrate(&mut self) -> Result<()> {
        let v = self.schema_version()?;
        if v > SCHEMA_VERSION {
            bail!(
                "{}: schema version {v} is newer than this build's {SCHEMA_VERSION}; use a newer pedigree",
                self.path.display()
            );
        }
        for (i, sql) in MIGRATIONS.iter().enumerate().skip(v as usize) {
            let tx = self.conn.transaction()?;
            tx.execute_batch(sql)
                .with_context(|| format!("migrating the store to schema {}", i + 1))?;
            tx.pragma_update(None, "user_version", (i + 1) as u32)?;
            tx.commit()?;
        }
        Ok(())
    }

    /// A `meta` value.
    pub fn meta(&self, key: &str) -> Result<Option<String>> {
        Ok(self
            .conn
            .query_row("SELECT value FROM meta WHERE key = ?1", [key], |r| r.get(0))
            .optional()?)
    }

    /// Sets a `meta` value.
    pub fn set_meta(&mut self, key: &str, value: &str) -> Result<()> {
        self.conn.execute(
            "INSERT INTO meta (key, value) VALUES (?1, ?2) ON CONFLICT(key) DO UPDATE SET value = excluded.value",
            params![key, value],
        )?;
        Ok(())
    }

    /// Appends to the run's event log.
    pub fn event(&mut self, text: &str) -> Result<()> {
        self.conn.execute(
            "INSERT INTO events (at, text) VALUES (?1, ?2)",
            params![self.clock.now(), text],
        )?;
        Ok(())
    }

    /// The event log, oldest first.
    pub fn events(&self) -> Result<Vec<(f64, String)>> {
        let mut st = self
            .conn
            .prepare("SELECT at, text FROM events ORDER BY id")?;
        let rows = st.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    // ---- terrains --------------------------------------------------------

    /// Adds a terrain; returns its id.
    pub fn insert_terrain(
        &mut self,
        genome: &TerrainGenome,
        parent: Option<i64>,
        status: TerrainStatus,
        generation: u32,
    ) -> Result<i64> {
        let tx = self.conn.transaction()?;
        let t = self.clock.now();
        let id = insert_terrain(&tx, genome, parent, status, generation, t)?;
        tx.commit()?;
        Ok(id)
    }

    /// All terrains by id.
    pub fn terrains(&self) -> Result<Vec<Terrain>> {
        let mut st = self.conn.prepare(
            "SELECT id, genome, parent, status, generation, novelty, admitted, mutated, created_at FROM terrains ORDER BY id",
        )?;
        let rows = st.query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, Option<i64>>(2)?,
                r.get::<_, String>(3)?,
                r.get::<_, u32>(4)?,
                r.get::<_, Option<f64>>(5)?,
                r.get::<_, bool>(6)?,
                r.get::<_, bool>(7)?,
                r.get::<_, f64>(8)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (id, genome, parent, status, generation, novelty, admitted, mutated, created_at) =
                row?;
            out.push(Terrain {
                id,
                genome: unjson(&genome, "terrain genome")?,
                parent,
                status: TerrainStatus::parse(&status)?,
                generation,
                novelty,
                admitted,
                mutated,
                created_at,
            });
        }
        Ok(out)
    }

    /// Marks a terrain as mutated (its mutants were proposed).
    pub fn mark_mutated(&mut self, terrain: i64) -> Result<()> {
        self.conn
            .execute("UPDATE terrains SET mutated = 1 WHERE id = ?1", [terrain])?;
        Ok(())
    }

    /// Settles a round of candidates in one transaction: `admit` becomes
    /// active (counted for ANNECS, with its novelty), the rest are rejected,
    /// and `archive` (the oldest active ones beyond the cap) are archived.
    pub fn settle_candidates(
        &mut self,
        candidates: &[i64],
        admit: Option<(i64, f64)>,
        archive: &[i64],
    ) -> Result<()> {
        let tx = self.conn.transaction()?;
        for &c in candidates {
            let (status, novelty, admitted) = match admit {
                Some((a, n)) if a == c => ("active", Some(n), true),
                _ => ("rejected", None, false),
            };
            let n = tx.execute(
                "UPDATE terrains SET status = ?2, novelty = ?3, admitted = ?4 WHERE id = ?1 AND status = 'candidate'",
                params![c, status, novelty, admitted],
            )?;
            if n != 1 {
                bail!("terrain {c} is not a candidate");
            }
        }
        for &a in archive {
            tx.execute(
                "UPDATE terrains SET status = 'archived' WHERE id = ?1 AND status = 'active'",
                [a],
            )?;
        }
        tx.commit()?;
        Ok(())
    }

    // ---- species, edges, evaluations ------------------------------------

    /// All species by id.
    pub fn species(&self) -> Result<Vec<Species>> {
        let mut st = self.conn.prepare(
            "SELECT id, name, generation, blob, niche, provenance, job, created_at FROM species ORDER BY id",
        )?;
        let rows = st.query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, u32>(2)?,
                r.get::<_, String>(3)?,
                r.get::<_, String>(4)?,
                r.get::<_, String>(5)?,
                r.get::<_, i64>(6)?,
                r.get::<_, f64>(7)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (id, name, generation, blob, niche, provenance, job, created_at) = row?;
            out.push(Species {
                id,
                name,
                generation,
                blob,
                niche: unjson(&niche, "species niche")?,
                provenance: unjson(&provenance, "species provenance")?,
                job,
                created_at,
            });
        }
        Ok(out)
    }

    /// All edges.
    pub fn edges(&self) -> Result<Vec<Edge>> {
        let mut st = self.conn.prepare(
            "SELECT parent, child, schedule, terrains FROM edges ORDER BY child, parent",
        )?;
        let rows = st.query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, String>(3)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (parent, child, schedule, terrains) = row?;
            out.push(Edge {
                parent,
                child,
                schedule: unjson(&schedule, "edge schedule")?,
                terrains: unjson(&terrains, "edge terrains")?,
            });
        }
        Ok(out)
    }

    /// All evaluations.
    pub fn evaluations(&self) -> Result<Vec<Evaluation>> {
        let mut st = self.conn.prepare(
            "SELECT species, terrain, score, treats_per_episode, episodes, lo, hi, censored, sampled
             FROM evaluations ORDER BY species, terrain",
        )?;
        let rows = st.query_map([], |r| {
            let score: f64 = r.get(2)?;
            let censored: String = r.get(7)?;
            let sampled: Option<String> = r.get(8)?;
            Ok((
                Evaluation {
                    species: r.get(0)?,
                    terrain: r.get(1)?,
                    score,
                    interval: ScoreInterval {
                        d_star: score,
                        lo: r.get::<_, Option<f64>>(5)?.unwrap_or(score),
                        hi: r.get::<_, Option<f64>>(6)?.unwrap_or(score),
                        censored: Censoring::None,
                    },
                    sampled: None,
                    treats_per_episode: r.get(3)?,
                    episodes: r.get::<_, i64>(4)? as u64,
                },
                censored,
                sampled,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (mut e, censored, sampled) = row?;
            e.interval.censored = Censoring::from_name(&censored).ok_or_else(|| {
                anyhow!("unknown censoring `{censored}` in the evaluations table")
            })?;
            if let Some(text) = sampled {
                e.sampled = Some(serde_json::from_str(&text).with_context(|| {
                    format!(
                        "evaluation of species {} on terrain {}: sampled score `{text}`",
                        e.species, e.terrain
                    )
                })?);
            }
            out.push(e);
        }
        Ok(out)
    }

    // ---- jobs and leases --------------------------------------------------

    /// Queues a job; returns its id.
    pub fn insert_job(&mut self, spec: &JobSpec) -> Result<i64> {
        self.conn.execute(
            "INSERT INTO jobs (kind, spec, state, created_at) VALUES (?1, ?2, 'queued', ?3)",
            params![spec.kind(), json(spec), self.clock.now()],
        )?;
        Ok(self.conn.last_insert_rowid())
    }

    /// Queues a job and marks terrains as mutated, as one change.
    pub fn insert_job_with_candidates(
        &mut self,
        source: i64,
        candidates: &[TerrainGenome],
        generation: u32,
        make_spec: impl FnOnce(&[i64]) -> JobSpec,
    ) -> Result<(i64, Vec<i64>)> {
        let t = self.clock.now();
        let tx = self.conn.transaction()?;
        let mut ids = Vec::new();
        for g in candidates {
            ids.push(insert_terrain(
                &tx,
                g,
                Some(source),
                TerrainStatus::Candidate,
                generation,
                t,
            )?);
        }
        tx.execute("UPDATE terrains SET mutated = 1 WHERE id = ?1", [source])?;
        let spec = make_spec(&ids);
        tx.execute(
            "INSERT INTO jobs (kind, spec, state, created_at) VALUES (?1, ?2, 'queued', ?3)",
            params![spec.kind(), json(&spec), t],
        )?;
        let job = tx.last_insert_rowid();
        tx.commit()?;
        Ok((job, ids))
    }

    /// All jobs with their leases.
    pub fn jobs(&self) -> Result<Vec<Job>> {
        let mut st = self.conn.prepare(
            "SELECT j.id, j.spec, j.state, j.attempt, j.failures, j.done_attempt, j.done_worker, j.created_at, j.finished_at,
                    l.attempt, l.worker, l.granted_at, l.last_seen, l.progress
             FROM jobs j LEFT JOIN leases l ON l.job = j.id ORDER BY j.id",
        )?;
        let rows = st.query_map([], |r| {
            Ok((
                (
                    r.get::<_, i64>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                    r.get::<_, u32>(3)?,
                    r.get::<_, String>(4)?,
                    r.get::<_, Option<u32>>(5)?,
                    r.get::<_, Option<String>>(6)?,
                    r.get::<_, f64>(7)?,
                    r.get::<_, Option<f64>>(8)?,
                ),
                (
                    r.get::<_, Option<u32>>(9)?,
                    r.get::<_, Option<String>>(10)?,
                    r.get::<_, Option<f64>>(11)?,
                    r.get::<_, Option<f64>>(12)?,
                    r.get::<_, Option<String>>(13)?,
                ),
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (
                (id, spec, state, attempt, failures, done_attempt, done_worker, created_at, fin),
                (la, lw, lg, ls, lp),
            ) = row?;
            let lease = match (la, lw, lg, ls) {
                (Some(attempt), Some(worker), Some(granted_at), Some(last_seen)) => {
                    Some(LeaseRow {
                        attempt,
                        worker,
                        granted_at,
                        last_seen,
                        progress: lp.map(|p| unjson(&p, "lease progress")).transpose()?,
                    })
                }
                _ => None,
            };
            out.push(Job {
                id,
                spec: unjson(&spec, "job spec")?,
                state: JobState::parse(&state)?,
                attempt,
                failures: unjson(&failures, "job failures")?,
                done_attempt,
                done_worker,
                created_at,
                finished_at: fin,
                lease,
            });
        }
        Ok(out)
    }

    /// Leases the oldest queued job to `worker`, bumping its attempt.
    pub fn grant_next(&mut self, worker: &str) -> Result<Option<(i64, u32, JobSpec)>> {
        let tx = self.conn.transaction()?;
        let next: Option<(i64, u32, String)> = tx
            .query_row(
                "SELECT id, attempt, spec FROM jobs WHERE state = 'queued' ORDER BY id LIMIT 1",
                [],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .optional()?;
        let Some((id, attempt, spec)) = next else {
            return Ok(None);
        };
        let attempt = attempt + 1;
        tx.execute(
            "UPDATE jobs SET state = 'leased', attempt = ?2 WHERE id = ?1",
            params![id, attempt],
        )?;
        let t = self.clock.now();
        tx.execute(
            "INSERT INTO leases (job, attempt, worker, granted_at, last_seen) VALUES (?1, ?2, ?3, ?4, ?4)
             ON CONFLICT(job) DO UPDATE SET attempt = excluded.attempt, worker = excluded.worker,
               granted_at = excluded.granted_at, last_seen = excluded.last_seen, progress = NULL",
            params![id, attempt, worker, t],
        )?;
        tx.commit()?;
        Ok(Some((id, attempt, unjson(&spec, "job spec")?)))
    }

    /// What a report from `worker` under `(job, attempt)` amounts to.
    pub fn fence(&self, job: i64, attempt: u32, worker: &str) -> Result<Fence> {
        fence(&self.conn, job, attempt, worker)
    }

    /// Records progress under a live lease (refreshing it); false when the
    /// lease is not live (a stale worker).
    pub fn touch_lease(&mut self, p: &Progress) -> Result<bool> {
        let n = self.conn.execute(
            "UPDATE leases SET last_seen = ?4, progress = ?5
             WHERE job = ?1 AND attempt = ?2 AND worker = ?3
               AND EXISTS (SELECT 1 FROM jobs WHERE id = ?1 AND state = 'leased')",
            params![p.job, p.attempt, p.worker, self.clock.now(), json(p)],
        )?;
        Ok(n == 1)
    }

    /// Gives every live lease a fresh `last_seen` (at a manager restart, so
    /// the workers get a full lease to reappear).
    pub fn refresh_leases(&mut self) -> Result<()> {
        self.conn.execute(
            "UPDATE leases SET last_seen = ?1 WHERE job IN (SELECT id FROM jobs WHERE state = 'leased')",
            [self.clock.now()],
        )?;
        Ok(())
    }

    /// Ends the lease of `(job, attempt)` with a failure: the job is queued
    /// again, or failed once it has failed `max_attempts` times. Returns the
    /// new state, or `None` when that lease was not live.
    pub fn fail_attempt(
        &mut self,
        job: i64,
        attempt: u32,
        reason: &str,
        max_attempts: u32,
    ) -> Result<Option<JobState>> {
        let tx = self.conn.transaction()?;
        let row: Option<(String, u32, String)> = tx
            .query_row(
                "SELECT state, attempt, failures FROM jobs WHERE id = ?1",
                [job],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .optional()?;
        let Some((state, current, failures)) = row else {
            return Ok(None);
        };
        if state != "leased" || current != attempt {
            return Ok(None);
        }
        let mut failures: Vec<String> = unjson(&failures, "job failures")?;
        failures.push(format!("attempt {attempt}: {reason}"));
        let new = if failures.len() as u32 >= max_attempts {
            JobState::Failed
        } else {
            JobState::Queued
        };
        tx.execute(
            "UPDATE jobs SET state = ?2, failures = ?3, finished_at = CASE WHEN ?2 = 'failed' THEN ?4 ELSE NULL END WHERE id = ?1",
            params![job, new.as_str(), json(&failures), self.clock.now()],
        )?;
        tx.execute("DELETE FROM leases WHERE job = ?1", [job])?;
        tx.commit()?;
        Ok(Some(new))
    }

    /// Puts the job of a live lease `(job, attempt)` back in the queue
    /// without counting a failure (its worker was stopped on purpose).
    /// Returns false when that lease was not live.
    pub fn release_attempt(&mut self, job: i64, attempt: u32) -> Result<bool> {
        let tx = self.conn.transaction()?;
        let n = tx.execute(
            "UPDATE jobs SET state = 'queued' WHERE id = ?1 AND state = 'leased' AND attempt = ?2",
            params![job, attempt],
        )?;
        if n == 1 {
            tx.execute("DELETE FROM leases WHERE job = ?1", [job])?;
        }
        tx.commit()?;
        Ok(n == 1)
    }

    /// Counts a train job's result: the species, its edges and its scores,
    /// and the job done — all or nothing. Returns the new species' id, or
    /// `Ok(None)` when this attempt's result was already counted.
    pub fn complete_train(
        &mut self,
        job: i64,
        attempt: u32,
        worker: &str,
        species: &NewSpecies,
        scores: &[Score],
    ) -> Result<Option<i64>> {
        let tx = self.conn.transaction()?;
        match fence(&tx, job, attempt, worker)? {
            Fence::Current => {}
            Fence::AlreadyCounted => return Ok(None),
            Fence::Refused(why) => bail!(why),
        }
        let t = self.clock.now();
        let id = insert_species(&tx, job, species, t)?;
        for s in scores {
            insert_score(&tx, id, s, job, t)?;
        }
        finish_job(&tx, job, attempt, worker, t)?;
        tx.commit()?;
        Ok(Some(id))
    }

    /// Adds a species trained elsewhere (a sweep's given parent checkpoint)
    /// with a job that records it, done at once — all or nothing. Returns
    /// the species' id.
    pub fn import_species(&mut self, spec: &JobSpec, species: &NewSpecies) -> Result<i64> {
        let tx = self.conn.transaction()?;
        let t = self.clock.now();
        tx.execute(
            "INSERT INTO jobs (kind, spec, state, attempt, done_attempt, done_worker, created_at, finished_at)
             VALUES (?1, ?2, 'done', 1, 1, 'import', ?3, ?3)",
            params![spec.kind(), json(spec), t],
        )?;
        let job = tx.last_insert_rowid();
        let id = insert_species(&tx, job, species, t)?;
        tx.commit()?;
        Ok(id)
    }

    /// Counts an evaluate job's result. Returns false when this attempt's
    /// result was already counted.
    pub fn complete_eval(
        &mut self,
        job: i64,
        attempt: u32,
        worker: &str,
        scores: &[Score],
    ) -> Result<bool> {
        let tx = self.conn.transaction()?;
        match fence(&tx, job, attempt, worker)? {
            Fence::Current => {}
            Fence::AlreadyCounted => return Ok(false),
            Fence::Refused(why) => bail!(why),
        }
        let t = self.clock.now();
        for s in scores {
            insert_score(&tx, s.species, s, job, t)?;
        }
        finish_job(&tx, job, attempt, worker, t)?;
        tx.commit()?;
        Ok(true)
    }
}

fn insert_terrain(
    tx: &Transaction,
    genome: &TerrainGenome,
    parent: Option<i64>,
    status: TerrainStatus,
    generation: u32,
    t: f64,
) -> Result<i64> {
    tx.execute(
        "INSERT INTO terrains (genome, label, parent, status, generation, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
        params![json(genome), genome.to_string(), parent, status.as_str(), generation, t],
    )?;
    Ok(tx.last_insert_rowid())
}

fn insert_score(tx: &Transaction, species: i64, s: &Score, job: i64, t: f64) -> Result<()> {
    let finite = |i: &ScoreInterval| {
        i.d_star.is_finite() && i.lo.is_finite() && i.hi.is_finite() && i.lo <= i.hi
    };
    if !finite(&s.score)
        || !s.sampled.as_ref().is_none_or(finite)
        || !s.treats_per_episode.is_finite()
    {
        bail!(
            "score of species {species} on terrain {} is not finite",
            s.terrain
        );
    }
    tx.execute(
        "INSERT INTO evaluations (species, terrain, score, treats_per_episode, episodes, job, created_at,
                                  lo, hi, censored, sampled)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)
         ON CONFLICT(species, terrain) DO UPDATE SET score = excluded.score,
           treats_per_episode = excluded.treats_per_episode, episodes = excluded.episodes,
           job = excluded.job, created_at = excluded.created_at, lo = excluded.lo,
           hi = excluded.hi, censored = excluded.censored, sampled = excluded.sampled",
        params![
            species,
            s.terrain,
            s.score.d_star,
            s.treats_per_episode,
            s.episodes as i64,
            job,
            t,
            s.score.lo,
            s.score.hi,
            s.score.censored.name(),
            s.sampled.as_ref().map(json),
        ],
    )
    .with_context(|| format!("score of species {species} on terrain {}", s.terrain))?;
    Ok(())
}

fn finish_job(tx: &Transaction, job: i64, attempt: u32, worker: &str, t: f64) -> Result<()> {
    tx.execute(
        "UPDATE jobs SET state = 'done', done_attempt = ?2, done_worker = ?3, finished_at = ?4 WHERE id = ?1",
        params![job, attempt, worker, t],
    )?;
    tx.execute("DELETE FROM leases WHERE job = ?1", [job])?;
    Ok(())
}

fn fence(conn: &Connection, job: i64, attempt: u32, worker: &str) -> Result<Fence> {
    let row: Option<(String, Option<u32>, Option<String>)> = conn
        .query_row(
            "SELECT state, done_attempt, done_worker FROM jobs WHERE id = ?1",
            [job],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
        )
        .optional()?;
    let Some((state, done_attempt, done_worker)) = row else {
        return Ok(Fence::Refused(format!("job {job} does not exist")));
    };
    match state.as_str() {
        "done" if done_attempt == Some(attempt) && done_worker.as_deref() == Some(worker) => {
            Ok(Fence::AlreadyCounted)
        }
        "done" => Ok(Fence::Refused(format!(
            "job {job} is already done (attempt {} by {}); this result of attempt {attempt} by {worker} is not counted",
            done_attempt.unwrap_or(0),
            done_worker.unwrap_or_default()
        ))),
        "failed" => Ok(Fence::Refused(format!("job {job} has failed for good"))),
        _ => {
            let lease: Option<(u32, String)> = conn
                .query_row(
                    "SELECT attempt, worker FROM leases WHERE job = ?1",
                    [job],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .optional()?;
            match lease {
                Some((a, w)) if a == attempt && w == worker => Ok(Fence::Current),
                Some((a, w)) => Ok(Fence::Refused(format!(
                    "the lease of job {job} is now attempt {a} held by {w}; attempt {attempt} by {worker} is stale"
                ))),
                None => Ok(Fence::Refused(format!(
                    "job {job} is not leased (its lease of attempt {attempt} expired or was released)"
                ))),
            }
        }
    }
}

/// Inserts a species named `s<id>` made by `job`, with its parent edges.
fn insert_species(
    tx: &rusqlite::Transaction<'_>,
    job: i64,
    species: &NewSpecies,
    t: f64,
) -> Result<i64> {
    tx.execute(
        "INSERT INTO species (name, generation, blob, niche, provenance, job, created_at)
         VALUES ('pending', ?1, ?2, ?3, ?4, ?5, ?6)",
        params![
            species.generation,
            species.blob,
            json(&species.niche),
            json(&species.provenance),
            job,
            t
        ],
    )?;
    let id = tx.last_insert_rowid();
    tx.execute(
        "UPDATE species SET name = ?2 WHERE id = ?1",
        params![id, format!("s{id}")],
    )?;
    for (parent, terrains) in &species.parents {
        tx.execute(
            "INSERT INTO edges (parent, child, schedule, terrains) VALUES (?1, ?2, ?3, ?4)",
            params![
                parent,
                id,
                json(&species.provenance.schedule),
                json(terrains)
            ],
        )
        .with_context(|| format!("edge {parent} → {id}"))?;
    }
    Ok(id)
}

/// The store of run folder `dir`.
pub fn store_path(run_dir: &Path) -> PathBuf {
    run_dir.join("pedigree.db")
}

/// Opens the run folder's store read-only, naming the run in errors.
pub fn open_run(run_dir: &Path) -> Result<Store> {
    Store::open_read_only(&store_path(run_dir))
        .map_err(|e| anyhow!("run {}: {e:#}", run_dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{EvalSpec, TerrainRef};
    use pedigree_proto::TerrainKind;

    fn eval_job() -> JobSpec {
        JobSpec::Evaluate(EvalSpec {
            species: Vec::new(),
            terrains: vec![TerrainRef {
                id: 1,
                genome: TerrainGenome::new(TerrainKind::Flat, 0.0, 0),
            }],
            rungs: 1,
            envs_per_rung: 1,
            max_distance: 2.0,
            env_toml: String::new(),
            seed: 0,
            stochastic: false,
        })
    }

    fn provenance() -> Provenance {
        Provenance {
            schedule: BlendSchedule::Constant { weight: 0.0 },
            budget: BudgetConfig::default(),
            iterations: 1,
            env_steps: 1,
            train_s: 1.0,
            worker: "w".into(),
            log: None,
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
            let (j, a, _) = s.grant_next("w").unwrap().unwrap();
            assert_eq!(j, job);
            s.complete_train(
                job,
                a,
                "w",
                &NewSpecies {
                    generation: 0,
                    blob: "b".into(),
                    niche: vec![1],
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
        let (_, a, _) = s.grant_next("w").unwrap().unwrap();
        let err = s
            .complete_train(
                job,
                a,
                "w",
                &NewSpecies {
                    generation: 1,
                    blob: "b".into(),
                    niche: vec![1],
                    provenance: provenance(),
                    parents: vec![(1, vec![1]), (9, vec![1])],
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
        let (_, a, _) = s.grant_next("w").unwrap().unwrap();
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
            species: 1,
            terrain: 1,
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
        let (_, a, _) = s.grant_next("w").unwrap().unwrap();
        let score = |species, terrain| Score {
            species,
            terrain,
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
        let (_, a1, _) = s.grant_next("w1").unwrap().unwrap();
        assert_eq!(a1, 1);
        // w1 freezes; its lease is released and w2 gets attempt 2.
        assert_eq!(
            s.fail_attempt(job, a1, "no progress", 3).unwrap(),
            Some(JobState::Queued)
        );
        let (_, a2, _) = s.grant_next("w2").unwrap().unwrap();
        assert_eq!(a2, 2);
        // w1 comes back with its stale result: refused.
        assert!(matches!(s.fence(job, a1, "w1").unwrap(), Fence::Refused(_)));
        assert!(s.complete_eval(job, a1, "w1", &[]).is_err());
        // w2's result counts once; its duplicate is acknowledged, not counted.
        assert_eq!(s.fence(job, a2, "w2").unwrap(), Fence::Current);
        assert!(s.complete_eval(job, a2, "w2", &[]).unwrap());
        assert_eq!(s.fence(job, a2, "w2").unwrap(), Fence::AlreadyCounted);
        assert!(!s.complete_eval(job, a2, "w2", &[]).unwrap());
        // A failure report for a done job changes nothing.
        assert_eq!(s.fail_attempt(job, a2, "late", 3).unwrap(), None);
        assert_eq!(s.jobs().unwrap()[0].state, JobState::Done);
        assert!(matches!(s.fence(99, 1, "w2").unwrap(), Fence::Refused(_)));
    }

    #[test]
    fn a_job_failing_max_attempts_times_is_failed_with_its_reasons() {
        let (_d, mut s) = store_with(0);
        let job = s.insert_job(&eval_job()).unwrap();
        for i in 1..=2 {
            let (_, a, _) = s.grant_next("w").unwrap().unwrap();
            assert_eq!(a, i);
            s.fail_attempt(job, a, &format!("boom {i}"), 2).unwrap();
        }
        let j = &s.jobs().unwrap()[0];
        assert_eq!(j.state, JobState::Failed);
        assert_eq!(j.failures, vec!["attempt 1: boom 1", "attempt 2: boom 2"]);
        assert!(s.grant_next("w").unwrap().is_none());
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
}
