//! The durable state of a run: `runs/<name>/pedigree.db`, SQLite in WAL
//! mode with `synchronous = FULL`, one writer (the manager). Species,
//! edges, terrains, evaluations, jobs and leases; every state change is one
//! transaction, so a killed manager restarts from a consistent store.
//! Readers (`pedigree status`, `tree`, the `evolve` display) open it
//! read-only.
//!
//! | file | holds |
//! | --- | --- |
//! | this one | open (and migrate: `migrations/*.sql`, one per schema step), meta, events |
//! | `pool.rs` | terrains, species, edges, evaluations |
//! | `queue.rs` | jobs, their leases and fencing, the results that complete them |
//! | `clock.rs` | where the store reads the time |

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_proto::{Censoring, ScoreInterval, TerrainGenome};
use rusqlite::{params, Connection, OpenFlags, OptionalExtension, Transaction};
use serde::{Deserialize, Serialize};

use pedigree_evo::ids::{JobId, SpeciesId, TerrainId};
use pedigree_evo::job::{JobSpec, Progress, Score};
use pedigree_evo::records::{
    Edge, Evaluation, Job, JobState, LeaseRow, Provenance, Species, Terrain, TerrainStatus,
};

/// The schema this build writes. Older stores are migrated forward at open;
/// a newer one is refused.
pub const SCHEMA_VERSION: u32 = MIGRATIONS.len() as u32;

mod clock;
mod pool;
mod queue;
#[cfg(test)]
mod tests;

pub use clock::{Clock, ManualClock, SystemClock};
pub use queue::{Fence, NewSpecies};

/// Migrations, the i-th taking schema i to i + 1: `migrations/*.sql`.
const MIGRATIONS: &[&str] = &[
    include_str!("migrations/0001_initial.sql"),
    include_str!("migrations/0002_score_intervals.sql"),
    include_str!("migrations/0003_lease_sessions.sql"),
];

/// The store.
pub struct Store {
    conn: Connection,
    path: PathBuf,
    clock: std::sync::Arc<dyn Clock>,
    /// Every job's spec read so far, by id. A spec never changes once its
    /// job is inserted and ids only grow, so [`Store::jobs`] parses each
    /// spec once (when the manager re-read every job after each change,
    /// parsing the specs again was most of its CPU at hundreds of workers).
    specs: std::sync::Mutex<std::collections::BTreeMap<i64, JobSpec>>,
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
        // The manager reads whole tables after each result: a page cache
        // (of up to 64 MiB) that holds the store saves re-reading it from
        // the OS each time (a fifth of its time at 256 workers with the
        // default 2 MiB).
        conn.pragma_update(None, "cache_size", -65536)?;
        let mut store = Store {
            conn,
            path: path.to_path_buf(),
            clock,
            specs: Default::default(),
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
            specs: Default::default(),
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

    /// What SQLite's own checks find wrong: `PRAGMA integrity_check`
    /// (pages, indexes, constraints) and `PRAGMA foreign_key_check`;
    /// empty when the file is whole.
    pub fn integrity_problems(&self) -> Result<Vec<String>> {
        let mut out = Vec::new();
        let mut st = self.conn.prepare("PRAGMA integrity_check")?;
        for row in st.query_map([], |r| r.get::<_, String>(0))? {
            let row = row?;
            if row != "ok" {
                out.push(format!("integrity_check: {row}"));
            }
        }
        let mut st = self.conn.prepare("PRAGMA foreign_key_check")?;
        let rows = st.query_map([], |r| {
            Ok(format!(
                "foreign_key_check: row {} of {} points at a missing {}",
                r.get::<_, Option<i64>>(1)?.unwrap_or(-1),
                r.get::<_, String>(0)?,
                r.get::<_, String>(2)?
            ))
        })?;
        for row in rows {
            out.push(row?);
        }
        Ok(out)
    }

    // ---- terrains --------------------------------------------------------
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
