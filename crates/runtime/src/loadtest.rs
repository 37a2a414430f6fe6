//! The control plane under load (`pedigree bench control-plane`): one
//! real manager, its SQLite store, blob store and mutual TLS, run with
//! [`LoadPolicy`] (a queue of specialist jobs kept full), against N
//! simulated workers. Each worker is a zenoh session of its own holding
//! the run's worker certificate and speaks `pedigree worker`'s protocol
//! (liveliness token, claim, progress every `progress_s`, checkpoint and
//! training-log uploads, report, retries while the manager is away) but
//! trains nothing: a job "runs" for `job_s` seconds and its product is the
//! same small real policy, each upload made distinct. So what the manager
//! is asked is what a Slurm array of N workers asks of it, and what it
//! costs is measured: [`drive`] times every claim, upload and report;
//! [`check`] asks the store afterwards whether every job was done exactly
//! once.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_evo::config::{EvolveConfig, MINIMAL};
use pedigree_evo::ids::{JobId, SpeciesId};
use pedigree_evo::job::{JobSpec, Progress, Score};
use pedigree_evo::records::JobState;
use pedigree_evo::run::RunDefinition;
use pedigree_evo::selection::{Action, SelectionPolicy, State};
use pedigree_learn::checkpoint::sha256_hex;
use pedigree_proto::ScoreInterval;

use crate::control::{self, Keys, Security};
use crate::credentials::{self, Credentials, Role};
use crate::link::Link;
use crate::wire::{
    self, Ack, BlobKind, ClaimReply, ClaimRequest, JobReport, Lease, Outcome, Resources, Upload,
    MAX_CONTROL_BYTES,
};

/// Keeps `open` specialist jobs queued or leased until `jobs` have been
/// made, then lets the run complete. Stateless over the store's jobs, so
/// a restarted manager goes on where the killed one stood.
#[derive(Debug, Clone, Copy)]
pub struct LoadPolicy {
    /// Jobs in the whole run.
    pub jobs: usize,
    /// Jobs kept queued or leased at once (above the worker count, so no
    /// worker waits for the policy).
    pub open: usize,
}

impl SelectionPolicy for LoadPolicy {
    fn next(&mut self, s: &State) -> Option<Action> {
        if s.jobs.len() >= self.jobs {
            return None;
        }
        let open = s
            .jobs
            .iter()
            .filter(|j| matches!(j.state, JobState::Queued | JobState::Leased))
            .count();
        if open >= self.open {
            return None;
        }
        let terrains: Vec<_> = s.active().map(|t| t.id).collect();
        let terrain = *terrains.get(s.jobs.len() % terrains.len().max(1))?;
        Some(Action::Specialist { terrain })
    }
}

/// The run a load test's manager opens: the smallest evolution's config
/// (two terrains, so each report carries two scores) under `name`,
/// listening on `listen`, with [`LoadPolicy`]. A restart must be given the
/// same numbers. `front_door`: `control.front_door`.
pub fn definition(
    name: &str,
    listen: &str,
    jobs: usize,
    open: usize,
    front_door: bool,
) -> Result<RunDefinition> {
    let text = format!(
        "{}\n[control]\nlisten = {}\nfront_door = {front_door}\n[jobs]\nlease_s = 30\nmax_attempts = 3\n",
        MINIMAL.replacen("name = \"t\"", &format!("name = {}", toml_str(name)), 1),
        toml_str(listen)
    );
    let config = EvolveConfig::from_toml_str(&text, Path::new("control-plane load test"))?;
    Ok(RunDefinition {
        config,
        policy: Box::new(LoadPolicy { jobs, open }),
        extra_config: Some(format!("load test: {jobs} jobs, {open} open")),
        imports: Vec::new(),
    })
}

fn toml_str(s: &str) -> String {
    toml::Value::String(s.into()).to_string()
}

/// What the simulated workers do.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// The run's name (its key prefix).
    pub run: String,
    /// The run folder (its worker credentials are read from it).
    pub run_dir: PathBuf,
    /// The manager's endpoint (`tls/…`).
    pub connect: String,
    /// Simulated workers, each its own zenoh session.
    pub workers: usize,
    /// How long a job "runs", s.
    pub job_s: f64,
    /// Progress is published this often while a job runs, s.
    pub progress_s: f64,
    /// The policy every job "trains" (made distinct per job by its
    /// provenance) and its weights.
    pub product: (pedigree_learn::Manifest, Vec<u8>),
    /// The workers give up after this long.
    pub deadline: Duration,
}

/// What the simulated workers saw, together.
#[derive(Debug, Default, Clone)]
pub struct Tally {
    /// Round trip of every answered claim, s.
    pub claim_s: Vec<f64>,
    /// Round trip of every answered upload, s.
    pub upload_s: Vec<f64>,
    /// Round trip of every answered report, s.
    pub report_s: Vec<f64>,
    /// Claims answered with a job.
    pub leases: usize,
    /// Claims answered with "wait".
    pub waits: usize,
    /// Queries nobody answered in time (the manager away or swamped).
    pub unanswered: usize,
    /// Progress messages published.
    pub progress: usize,
    /// Bytes uploaded.
    pub uploaded_bytes: u64,
    /// For each job, the workers whose report of it was accepted.
    pub accepted: BTreeMap<JobId, BTreeSet<String>>,
    /// Reports or uploads refused, with the manager's reason.
    pub refused: Vec<String>,
    /// Workers that heard "the run is complete".
    pub told_done: usize,
    /// Workers that stopped at the deadline instead.
    pub timed_out: usize,
    /// Errors that ended a worker.
    pub errors: Vec<String>,
}

impl Tally {
    fn merge(&mut self, o: Tally) {
        self.claim_s.extend(o.claim_s);
        self.upload_s.extend(o.upload_s);
        self.report_s.extend(o.report_s);
        self.leases += o.leases;
        self.waits += o.waits;
        self.unanswered += o.unanswered;
        self.progress += o.progress;
        self.uploaded_bytes += o.uploaded_bytes;
        for (job, who) in o.accepted {
            self.accepted.entry(job).or_default().extend(who);
        }
        self.refused.extend(o.refused);
        self.told_done += o.told_done;
        self.timed_out += o.timed_out;
        self.errors.extend(o.errors);
    }
}

/// What [`drive`] calls once halfway through a run.
pub type Midway = Box<dyn FnOnce() + Send>;

/// Runs `opts.workers` simulated workers against the manager until each
/// hears that the run is complete (or the deadline). `midway` is called
/// once, off the workers' threads, when half of `jobs` reports have been
/// accepted (the benchmark kills and restarts the manager there).
pub fn drive(opts: &LoadOptions, jobs: usize, midway: Option<Midway>) -> Result<Tally> {
    let credentials = Credentials::load(&credentials::worker_dir(&opts.run_dir), Role::Worker)?;
    let zcfg = control::session_config(
        Security::Run {
            credentials: &credentials,
            run: &opts.run,
        },
        None,
        Some(&opts.connect),
    )?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let accepted = Arc::new(AtomicUsize::new(0));
    let midway = Arc::new(Mutex::new(midway));
    let until = Instant::now() + opts.deadline;
    rt.block_on(async {
        let mut set = tokio::task::JoinSet::new();
        for i in 0..opts.workers {
            let sim = SimWorker {
                id: format!("load{i:04}"),
                keys: Keys::new(&opts.run),
                opts: opts.clone(),
                until,
                accepted: accepted.clone(),
                half: jobs.div_ceil(2),
                midway: midway.clone(),
            };
            let zcfg = zcfg.clone();
            set.spawn(async move { sim.run(zcfg).await });
        }
        let mut tally = Tally::default();
        while let Some(done) = set.join_next().await {
            tally.merge(done.map_err(|e| anyhow!("a simulated worker panicked: {e}"))?);
        }
        Ok(tally)
    })
}

/// How long a simulated worker waits for a manager that is not there.
const MANAGER_TIMEOUT: Duration = Duration::from_secs(60);

struct SimWorker {
    id: String,
    keys: Keys,
    opts: LoadOptions,
    until: Instant,
    accepted: Arc<AtomicUsize>,
    half: usize,
    midway: Arc<Mutex<Option<Midway>>>,
}

impl SimWorker {
    async fn run(self, zcfg: zenoh::Config) -> Tally {
        let mut tally = Tally::default();
        if let Err(e) = self.work(zcfg, &mut tally).await {
            tally.errors.push(format!("{}: {e:#}", self.id));
        }
        tally
    }

    async fn work(&self, zcfg: zenoh::Config, tally: &mut Tally) -> Result<()> {
        // A real worker's line, without its watcher: these workers hear
        // the manager at every step, so it would never reopen.
        let what = format!("{} → {}", self.id, self.opts.connect);
        let link = Link::open(zcfg, &what, self.keys.clone(), &self.id, |_: &str| {}).await?;
        let session = link.session();
        let claim = wire::encode(&ClaimRequest {
            worker: self.id.clone(),
            host: control::host_name(),
            session: link.session_id().to_string(),
            resources: Resources {
                cpus: 1,
                cuda_devices: 0,
            },
        });
        let result = loop {
            if Instant::now() > self.until {
                tally.timed_out += 1;
                break Ok(());
            }
            self.wait_for_manager(&session).await?;
            let started = Instant::now();
            let Some(bytes) = control::ask(
                &session,
                &self.keys.claim(),
                claim.clone(),
                Duration::from_secs(10),
            )
            .await?
            else {
                tally.unanswered += 1;
                continue;
            };
            tally.claim_s.push(started.elapsed().as_secs_f64());
            match wire::decode::<ClaimReply>(&bytes, MAX_CONTROL_BYTES)? {
                ClaimReply::Done => {
                    tally.told_done += 1;
                    break Ok(());
                }
                ClaimReply::Wait { retry_s } => {
                    tally.waits += 1;
                    tokio::time::sleep(Duration::from_secs_f64(retry_s.clamp(0.1, 30.0))).await;
                }
                ClaimReply::Job { lease, spec } => {
                    tally.leases += 1;
                    self.job(&session, &lease, &spec, tally).await?;
                }
            }
        };
        link.close().await;
        result
    }

    /// As `pedigree worker` does before each claim: the manager's token,
    /// waited for a minute at most (as `--manager-timeout-s` bounds it).
    async fn wait_for_manager(&self, session: &zenoh::Session) -> Result<()> {
        let since = Instant::now();
        while Instant::now() < self.until {
            if since.elapsed() > MANAGER_TIMEOUT {
                bail!(
                    "no manager answered at {} for {} s",
                    self.opts.connect,
                    MANAGER_TIMEOUT.as_secs()
                );
            }
            if control::manager_alive(session, &self.keys).await? {
                return Ok(());
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        Ok(())
    }

    /// One job: progress while it "runs", its two uploads, its report
    /// (retried while the manager is away, as `pedigree worker` retries).
    async fn job(
        &self,
        session: &zenoh::Session,
        lease: &Lease,
        spec: &JobSpec,
        tally: &mut Tally,
    ) -> Result<()> {
        let JobSpec::Train { eval, .. } = spec else {
            bail!("the load test's manager handed out a {} job", spec.kind());
        };
        let run_until = Instant::now() + Duration::from_secs_f64(self.opts.job_s);
        let mut iteration = 0;
        loop {
            iteration += 1;
            let p = Progress {
                worker: self.id.clone(),
                job: lease.job,
                attempt: lease.attempt,
                lease_key: lease.key,
                phase: pedigree_evo::job::Phase::Train,
                iteration,
                iterations: 3,
                steps_per_s: 0.0,
            };
            session
                .put(self.keys.progress(&self.id), wire::encode(&p))
                .await
                .map_err(|e| anyhow!("zenoh: {e}"))?;
            tally.progress += 1;
            let left = run_until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            tokio::time::sleep(left.min(Duration::from_secs_f64(self.opts.progress_s))).await;
        }
        let (manifest, weights) = &self.opts.product;
        let mut m = manifest.clone();
        m.provenance.run = format!("load-job-{}-attempt-{}", lease.job, lease.attempt);
        m.provenance.seed = lease.job.0 as u64;
        let bundle = crate::blob::pack_manifest(&m, weights.clone())?;
        let log =
            format!("iteration,mean_reward\n1,0\n2,0.5\n3,{}\n", lease.job.0 % 7).into_bytes();
        let mut blobs = Vec::new();
        for (kind, bytes) in [(BlobKind::Checkpoint, bundle), (BlobKind::TrainingLog, log)] {
            match self.upload(session, kind, bytes, tally).await? {
                Some(sha) => blobs.push(sha),
                // Refused or never answered: the job fails, as a real
                // worker's would.
                None => {
                    return self
                        .report(
                            session,
                            lease,
                            Outcome::Failed {
                                reason: "upload refused".into(),
                            },
                            tally,
                        )
                        .await
                }
            }
        }
        let scores = eval
            .terrains
            .iter()
            .map(|t| Score {
                species: SpeciesId::PRODUCT,
                terrain: t.id,
                score: ScoreInterval::exact(1.0 + (lease.job.0 % 5) as f64),
                sampled: None,
                treats_per_episode: 1.0,
                episodes: 8,
            })
            .collect();
        let outcome = Outcome::Trained {
            blob: blobs[0].clone(),
            iterations: 3,
            env_steps: 3 * 64 * 24,
            train_s: self.opts.job_s,
            eval_s: 0.0,
            log: Some(blobs[1].clone()),
            scores,
            along: Vec::new(),
        };
        self.report(session, lease, outcome, tally).await
    }

    async fn upload(
        &self,
        session: &zenoh::Session,
        kind: BlobKind,
        bytes: Vec<u8>,
        tally: &mut Tally,
    ) -> Result<Option<String>> {
        let sha = sha256_hex(&bytes);
        let size = bytes.len() as u64;
        let msg = wire::encode(&Upload {
            kind,
            sha256: sha.clone(),
            bytes,
        });
        while Instant::now() < self.until {
            let started = Instant::now();
            let Some(reply) = control::ask(
                session,
                &self.keys.upload(),
                msg.clone(),
                Duration::from_secs(20),
            )
            .await?
            else {
                tally.unanswered += 1;
                self.wait_for_manager(session).await?;
                continue;
            };
            tally.upload_s.push(started.elapsed().as_secs_f64());
            return Ok(match wire::decode::<Ack>(&reply, MAX_CONTROL_BYTES)? {
                Ack::Accepted => {
                    tally.uploaded_bytes += size;
                    Some(sha)
                }
                Ack::Refused(why) => {
                    tally.refused.push(format!("{}: upload: {why}", self.id));
                    None
                }
            });
        }
        Ok(None)
    }

    async fn report(
        &self,
        session: &zenoh::Session,
        lease: &Lease,
        outcome: Outcome,
        tally: &mut Tally,
    ) -> Result<()> {
        let msg = wire::encode(&JobReport {
            worker: self.id.clone(),
            lease: lease.clone(),
            outcome,
        });
        while Instant::now() < self.until {
            let started = Instant::now();
            let Some(reply) = control::ask(
                session,
                &self.keys.report(),
                msg.clone(),
                Duration::from_secs(20),
            )
            .await?
            else {
                tally.unanswered += 1;
                self.wait_for_manager(session).await?;
                continue;
            };
            tally.report_s.push(started.elapsed().as_secs_f64());
            match wire::decode::<Ack>(&reply, MAX_CONTROL_BYTES)? {
                Ack::Accepted => {
                    tally
                        .accepted
                        .entry(lease.job)
                        .or_default()
                        .insert(self.id.clone());
                    if self.accepted.fetch_add(1, Ordering::Relaxed) + 1 == self.half {
                        if let Some(f) = self.midway.lock().unwrap().take() {
                            tokio::task::spawn_blocking(f);
                        }
                    }
                }
                Ack::Refused(why) => tally
                    .refused
                    .push(format!("{}: job {}: {why}", self.id, lease.job)),
            }
            return Ok(());
        }
        Ok(())
    }
}

/// What the store says after a load test, against what the workers saw.
#[derive(Debug, Clone)]
pub struct Verdict {
    /// Jobs in the store.
    pub jobs: usize,
    /// Jobs done.
    pub done: usize,
    /// Species made (one per done job, or a result was counted twice or lost).
    pub species: usize,
    /// Scores stored.
    pub scores: usize,
    /// Jobs not done: queued, leased or failed.
    pub lost: Vec<String>,
    /// Jobs whose result was accepted from two workers, or whose species
    /// is not the one the accepting worker reported.
    pub doubled: Vec<String>,
    /// Bytes of the store (database and its write-ahead log).
    pub store_bytes: u64,
    /// Bytes of the blob store.
    pub blob_bytes: u64,
}

impl Verdict {
    /// Nothing lost, nothing counted twice.
    pub fn whole(&self, want_jobs: usize) -> bool {
        self.lost.is_empty()
            && self.doubled.is_empty()
            && self.jobs == want_jobs
            && self.done == want_jobs
            && self.species == want_jobs
    }
}

/// Reads the run's store (the manager gone) and checks every job against
/// the workers' tally: done exactly once, by the worker whose report was
/// accepted, with one species and its scores each.
pub fn check(run_dir: &Path, tally: &Tally) -> Result<Verdict> {
    let store = crate::store::open_run(run_dir)?;
    let jobs = store.jobs()?;
    let species = store.species()?;
    let scores = store.evaluations()?;
    let mut lost = Vec::new();
    let mut doubled = Vec::new();
    for j in &jobs {
        if j.state != JobState::Done {
            lost.push(format!(
                "job {} is {} after {} attempt(s){}",
                j.id,
                j.state.as_str(),
                j.attempt,
                j.failures
                    .last()
                    .map(|f| format!(": {f}"))
                    .unwrap_or_default()
            ));
            continue;
        }
        let by = tally.accepted.get(&j.id).cloned().unwrap_or_default();
        if by.len() != 1 || by.iter().next() != j.done_worker.as_ref() {
            doubled.push(format!(
                "job {}: done by {:?} in the store, accepted from {by:?}",
                j.id, j.done_worker
            ));
        }
    }
    let mut per_job: BTreeMap<i64, usize> = BTreeMap::new();
    for s in &species {
        *per_job.entry(s.job.0).or_default() += 1;
    }
    for (job, n) in per_job.iter().filter(|(_, n)| **n > 1) {
        doubled.push(format!("job {job} made {n} species"));
    }
    let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    let db = crate::store::store_path(run_dir);
    let mut wal = db.clone().into_os_string();
    wal.push("-wal");
    let blob_bytes = std::fs::read_dir(run_dir.join("blobs"))
        .with_context(|| run_dir.join("blobs").display().to_string())?
        .flatten()
        .map(|e| size(&e.path()))
        .sum();
    Ok(Verdict {
        jobs: jobs.len(),
        done: jobs.iter().filter(|j| j.state == JobState::Done).count(),
        species: species.len(),
        scores: scores.len(),
        lost,
        doubled,
        store_bytes: size(&db) + size(Path::new(&wal)),
        blob_bytes,
    })
}

/// The `q` quantile of `xs` (nearest rank), or NaN for none.
pub fn quantile(xs: &[f64], q: f64) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_nearest_rank() {
        let xs: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&xs, 0.5), 50.0);
        assert_eq!(quantile(&xs, 0.99), 99.0);
        assert_eq!(quantile(&xs, 1.0), 100.0);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn the_load_policy_keeps_its_queue_full_then_lets_the_run_end() {
        let dir = tempfile::tempdir().unwrap();
        let def = definition("load-unit", "tls/127.0.0.1:7447", 5, 3, true).unwrap();
        let m = crate::manager::Manager::open(def, dir.path()).unwrap();
        let store = crate::store::open_run(dir.path()).unwrap();
        let jobs = store.jobs().unwrap();
        assert_eq!(jobs.len(), 3, "three open at once");
        assert!(jobs.iter().all(|j| j.state == JobState::Queued));
        assert!(!m.is_complete());
        drop(m);
        // Another job count is another run.
        let other = definition("load-unit", "tls/127.0.0.1:7447", 6, 3, true).unwrap();
        let err = crate::manager::Manager::open(other, dir.path())
            .err()
            .unwrap();
        assert!(format!("{err:#}").contains("another config"), "{err:#}");
    }
}
