//! The job queue: jobs, their leases and fencing, and the results that
//! complete them.

use super::pool::{insert_score, insert_species, insert_terrain};
use super::*;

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
    /// Its generation (0 for a specialist).
    pub generation: u32,
    /// Blob sha (already in `blobs/`).
    pub blob: String,
    /// Training terrain ids.
    pub niche: Vec<TerrainId>,
    /// How it was trained: schedule, budget, parents' weights.
    pub provenance: Provenance,
    /// `(parent id, terrain ids it relabelled)`.
    pub parents: Vec<(SpeciesId, Vec<TerrainId>)>,
}

impl Store {
    /// Queues a job; returns its id.
    pub fn insert_job(&mut self, spec: &JobSpec) -> Result<JobId> {
        self.conn.execute(
            "INSERT INTO jobs (kind, spec, state, created_at) VALUES (?1, ?2, 'queued', ?3)",
            params![spec.kind(), json(spec), self.clock.now()],
        )?;
        Ok(JobId(self.conn.last_insert_rowid()))
    }

    /// Queues a job and marks terrains as mutated, as one change.
    pub fn insert_job_with_candidates(
        &mut self,
        source: TerrainId,
        candidates: &[TerrainGenome],
        generation: u32,
        make_spec: impl FnOnce(&[TerrainId]) -> JobSpec,
    ) -> Result<(JobId, Vec<TerrainId>)> {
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
        tx.execute("UPDATE terrains SET mutated = 1 WHERE id = ?1", [source.0])?;
        let spec = make_spec(&ids);
        tx.execute(
            "INSERT INTO jobs (kind, spec, state, created_at) VALUES (?1, ?2, 'queued', ?3)",
            params![spec.kind(), json(&spec), t],
        )?;
        let job = JobId(tx.last_insert_rowid());
        tx.commit()?;
        Ok((job, ids))
    }

    /// All jobs with their leases.
    pub fn jobs(&self) -> Result<Vec<Job>> {
        self.jobs_where("?2 IS NULL", None)
    }

    /// Job `id` with its lease.
    pub fn job(&self, id: JobId) -> Result<Job> {
        self.jobs_where("j.id = ?2", Some(id.0))?
            .pop()
            .ok_or_else(|| anyhow!("store: no job {id}"))
    }

    /// The jobs `filter` (an SQL condition on `?2`, given `id`) picks.
    fn jobs_where(&self, filter: &str, id: Option<i64>) -> Result<Vec<Job>> {
        let mut specs = self.specs.lock().unwrap_or_else(|e| e.into_inner());
        // Specs up to the highest id read before are in the cache.
        let known = specs.keys().next_back().copied().unwrap_or(0);
        let mut st = self.conn.prepare_cached(&format!(
            "SELECT j.id, CASE WHEN j.id <= ?1 THEN NULL ELSE j.spec END, j.state, j.attempt, j.failures, j.done_attempt, j.done_worker, j.created_at, j.finished_at,
                    l.attempt, l.worker, l.granted_at, l.last_seen, l.progress, l.session, l.lease_key
             FROM jobs j LEFT JOIN leases l ON l.job = j.id WHERE {filter} ORDER BY j.id"
        ))?;
        let rows = st.query_map(params![known, id], |r| {
            Ok((
                (
                    r.get::<_, i64>(0)?,
                    r.get::<_, Option<String>>(1)?,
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
                    r.get::<_, Option<String>>(14)?,
                    r.get::<_, Option<i64>>(15)?,
                ),
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (
                (id, spec, state, attempt, failures, done_attempt, done_worker, created_at, fin),
                (la, lw, lg, ls, lp, lsession, lkey),
            ) = row?;
            let lease = match (la, lw, lg, ls) {
                (Some(attempt), Some(worker), Some(granted_at), Some(last_seen)) => {
                    Some(LeaseRow {
                        attempt,
                        worker,
                        session: lsession.unwrap_or_default(),
                        // SQLite integers are signed: the key is stored bit for bit.
                        key: lkey.unwrap_or(0) as u64,
                        granted_at,
                        last_seen,
                        progress: lp.map(|p| unjson(&p, "lease progress")).transpose()?,
                    })
                }
                _ => None,
            };
            let spec = spec_of(&mut specs, &self.conn, id, spec)?;
            out.push(Job {
                id: JobId(id),
                spec,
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

    /// Leases the oldest queued job that `accepts` takes (what the worker
    /// can run) to `worker`'s zenoh `session`, bumping its attempt, under
    /// a fresh random key.
    pub fn grant_next(
        &mut self,
        worker: &str,
        session: &str,
        accepts: impl Fn(&JobSpec) -> bool,
    ) -> Result<Option<(JobId, u32, u64, JobSpec)>> {
        let tx = self.conn.transaction()?;
        let queued: Vec<(i64, u32)> = tx
            .prepare_cached("SELECT id, attempt FROM jobs WHERE state = 'queued' ORDER BY id")?
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?
            .collect::<rusqlite::Result<_>>()?;
        let mut specs = self.specs.lock().unwrap_or_else(|e| e.into_inner());
        let mut next = None;
        for (id, attempt) in queued {
            let spec = spec_of(&mut specs, &tx, id, None)?;
            if accepts(&spec) {
                next = Some((id, attempt, spec));
                break;
            }
        }
        let Some((id, attempt, spec)) = next else {
            return Ok(None);
        };
        let attempt = attempt + 1;
        tx.execute(
            "UPDATE jobs SET state = 'leased', attempt = ?2 WHERE id = ?1",
            params![id, attempt],
        )?;
        let t = self.clock.now();
        let key: u64 = rand::random();
        tx.execute(
            "INSERT INTO leases (job, attempt, worker, granted_at, last_seen, session, lease_key)
             VALUES (?1, ?2, ?3, ?4, ?4, ?5, ?6)
             ON CONFLICT(job) DO UPDATE SET attempt = excluded.attempt, worker = excluded.worker,
               granted_at = excluded.granted_at, last_seen = excluded.last_seen, progress = NULL,
               session = excluded.session, lease_key = excluded.lease_key",
            params![id, attempt, worker, t, session, key as i64],
        )?;
        tx.commit()?;
        Ok(Some((JobId(id), attempt, key, spec)))
    }

    /// What a report from `worker` under `(job, attempt)` with lease key
    /// `key` amounts to.
    pub fn fence(&self, job: JobId, attempt: u32, worker: &str, key: u64) -> Result<Fence> {
        fence(&self.conn, job, attempt, worker, Some(key))
    }

    /// Records progress under a live lease (refreshing it); false when the
    /// lease is not live (a stale worker) or the key is not the lease's.
    pub fn touch_lease(&mut self, p: &Progress) -> Result<bool> {
        let kept = Progress {
            lease_key: 0,
            ..p.clone()
        };
        let n = self.conn.execute(
            "UPDATE leases SET last_seen = ?4, progress = ?5
             WHERE job = ?1 AND attempt = ?2 AND worker = ?3 AND lease_key = ?6
               AND EXISTS (SELECT 1 FROM jobs WHERE id = ?1 AND state = 'leased')",
            params![
                p.job.0,
                p.attempt,
                p.worker,
                self.clock.now(),
                json(&kept),
                p.lease_key as i64
            ],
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

    /// Moves every live lease's last sign of life `seconds` later: the
    /// time its manager did not run, when nobody watched.
    pub fn shift_leases(&mut self, seconds: f64) -> Result<()> {
        self.conn.execute(
            "UPDATE leases SET last_seen = last_seen + ?1 WHERE job IN (SELECT id FROM jobs WHERE state = 'leased')",
            [seconds],
        )?;
        Ok(())
    }

    /// Ends the lease of `(job, attempt)` with a failure: the job is queued
    /// again, or failed once it has failed `max_attempts` times. Returns the
    /// new state, or `None` when that lease was not live.
    pub fn fail_attempt(
        &mut self,
        job: JobId,
        attempt: u32,
        reason: &str,
        max_attempts: u32,
    ) -> Result<Option<JobState>> {
        let tx = self.conn.transaction()?;
        let row: Option<(String, u32, String)> = tx
            .query_row(
                "SELECT state, attempt, failures FROM jobs WHERE id = ?1",
                [job.0],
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
            params![job.0, new.as_str(), json(&failures), self.clock.now()],
        )?;
        tx.execute("DELETE FROM leases WHERE job = ?1", [job.0])?;
        tx.commit()?;
        Ok(Some(new))
    }

    /// Puts the job of a live lease `(job, attempt)` back in the queue
    /// without counting a failure (its worker was stopped on purpose).
    /// Returns false when that lease was not live.
    pub fn release_attempt(&mut self, job: JobId, attempt: u32) -> Result<bool> {
        let tx = self.conn.transaction()?;
        let n = tx.execute(
            "UPDATE jobs SET state = 'queued' WHERE id = ?1 AND state = 'leased' AND attempt = ?2",
            params![job.0, attempt],
        )?;
        if n == 1 {
            tx.execute("DELETE FROM leases WHERE job = ?1", [job.0])?;
        }
        tx.commit()?;
        Ok(n == 1)
    }

    /// Counts a train job's result: the species, its edges and its scores,
    /// and the job done — all or nothing. Returns the new species' id, or
    /// `Ok(None)` when this attempt's result was already counted.
    pub fn complete_train(
        &mut self,
        job: JobId,
        attempt: u32,
        worker: &str,
        species: &NewSpecies,
        scores: &[Score],
    ) -> Result<Option<SpeciesId>> {
        let tx = self.conn.transaction()?;
        match fence(&tx, job, attempt, worker, None)? {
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
    pub fn import_species(&mut self, spec: &JobSpec, species: &NewSpecies) -> Result<SpeciesId> {
        let tx = self.conn.transaction()?;
        let t = self.clock.now();
        tx.execute(
            "INSERT INTO jobs (kind, spec, state, attempt, done_attempt, done_worker, created_at, finished_at)
             VALUES (?1, ?2, 'done', 1, 1, 'import', ?3, ?3)",
            params![spec.kind(), json(spec), t],
        )?;
        let job = JobId(tx.last_insert_rowid());
        let id = insert_species(&tx, job, species, t)?;
        tx.commit()?;
        Ok(id)
    }

    /// Counts an evaluate job's result. Returns false when this attempt's
    /// result was already counted.
    pub fn complete_eval(
        &mut self,
        job: JobId,
        attempt: u32,
        worker: &str,
        scores: &[Score],
    ) -> Result<bool> {
        let tx = self.conn.transaction()?;
        match fence(&tx, job, attempt, worker, None)? {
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

fn finish_job(tx: &Transaction, job: JobId, attempt: u32, worker: &str, t: f64) -> Result<()> {
    tx.execute(
        "UPDATE jobs SET state = 'done', done_attempt = ?2, done_worker = ?3, finished_at = ?4 WHERE id = ?1",
        params![job.0, attempt, worker, t],
    )?;
    tx.execute("DELETE FROM leases WHERE job = ?1", [job.0])?;
    Ok(())
}

/// `key` is checked when given (the manager's first look at a report);
/// inside a completing transaction it has been already.
fn fence(
    conn: &Connection,
    job: JobId,
    attempt: u32,
    worker: &str,
    key: Option<u64>,
) -> Result<Fence> {
    let row: Option<(String, Option<u32>, Option<String>)> = conn
        .query_row(
            "SELECT state, done_attempt, done_worker FROM jobs WHERE id = ?1",
            [job.0],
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
            let lease: Option<(u32, String, i64)> = conn
                .query_row(
                    "SELECT attempt, worker, lease_key FROM leases WHERE job = ?1",
                    [job.0],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
                )
                .optional()?;
            match lease {
                Some((a, w, k)) if a == attempt && w == worker => {
                    match key {
                        Some(key) if key as i64 != k => Ok(Fence::Refused(format!(
                            "the result for job {job} attempt {attempt} by {worker} does not carry its lease's key; not counted"
                        ))),
                        _ => Ok(Fence::Current),
                    }
                }
                Some((a, w, _)) => Ok(Fence::Refused(format!(
                    "the lease of job {job} is now attempt {a} held by {w}; attempt {attempt} by {worker} is stale"
                ))),
                None => Ok(Fence::Refused(format!(
                    "job {job} is not leased (its lease of attempt {attempt} expired or was released)"
                ))),
            }
        }
    }
}

/// Job `id`'s spec, parsed once (see [`Store::specs`]): from `text` when
/// the caller read it, else from the cache, else read by id.
fn spec_of(
    specs: &mut std::collections::BTreeMap<i64, JobSpec>,
    conn: &Connection,
    id: i64,
    text: Option<String>,
) -> Result<JobSpec> {
    let text = match text {
        Some(text) => text,
        None => {
            if let Some(spec) = specs.get(&id) {
                return Ok(spec.clone());
            }
            conn.prepare_cached("SELECT spec FROM jobs WHERE id = ?1")?
                .query_row([id], |r| r.get(0))?
        }
    };
    let spec: JobSpec = unjson(&text, "job spec")?;
    specs.insert(id, spec.clone());
    Ok(spec)
}
