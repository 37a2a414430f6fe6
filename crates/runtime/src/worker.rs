//! `pedigree worker`: one compute instance. It waits for the manager's
//! liveliness token, claims a job, fetches (and verifies) the parents'
//! blobs, runs the job's process graph through `pedigree launch`, scores the
//! product with `pedigree eval`, uploads the checkpoint and reports, while
//! publishing progress that keeps its lease alive. Its own liveliness token
//! tells the manager when it is gone.

use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_learn::checkpoint::sha256_hex;
use pedigree_learn::log::{column, Metrics};
use pedigree_learn::RunFolder;
use pedigree_proto::commands::{
    Actions, Command as _, EvalArgs, IpcCleanArgs, LaunchArgs, RunArgs, WorkerArgs,
};
use pedigree_proto::eval::{EvalReport, TerrainReport};
use pedigree_proto::{CheckpointRef, Name, TrainConfig};

use pedigree_evo::job::{
    AlongPoint, EvalSpec, JobSpec, Phase, Progress, Score, TerrainRef, TrainSpec,
};
use pedigree_evo::SpeciesId;

use crate::blob::{self, BlobError, BlobStore};
use crate::control::{self, Keys, Security};
use crate::credentials::{self, Credentials, Role};
use crate::disk;
use crate::link::Link;
use crate::proc::{spawn_logged, terminate};
use crate::wire::{
    self, Ack, BlobKind, BlobReply, ClaimReply, ClaimRequest, JobReport, Lease, Outcome, Resources,
    Upload, MAX_BLOB_BYTES, MAX_CONTROL_BYTES,
};

/// What `pedigree worker` is told.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// Its command line.
    pub args: WorkerArgs,
    /// This worker's folder: blob cache, job folders, logs (`args.dir` or
    /// its default).
    pub dir: PathBuf,
    /// The `pedigree` binary to spawn.
    pub binary: PathBuf,
}

struct Worker {
    opts: WorkerOptions,
    id: String,
    keys: Keys,
    /// The zenoh session (reopened when the manager goes unheard) and the
    /// session id in the token and in every claim.
    link: Arc<Link>,
    cache: BlobStore,
    stop: Arc<AtomicBool>,
    progress: Arc<Mutex<Option<Progress>>>,
    /// What it declares in every claim.
    resources: Resources,
}

/// What this worker has: the CPUs Slurm gave its task (else those this
/// process may run on) and the CUDA devices libtorch sees.
fn resources() -> Resources {
    let cpus = std::env::var("SLURM_CPUS_PER_TASK")
        .ok()
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get() as u32));
    Resources {
        cpus,
        cuda_devices: pedigree_learn::cuda_devices(),
    }
}

fn log(id: &str, text: &str) {
    eprintln!("worker {id}: {text}");
}

/// Runs the worker until the manager says the run is done, `max_jobs` are
/// done, or `stop` is raised.
///
/// A `tls/` endpoint is dialled with the run's worker credentials
/// (`--credentials`, default `runs/<run>/credentials/worker`), a `tcp/` one
/// with none (a manager with `control.auth = "none"`), and `--zenoh-config`
/// brings TLS of one's own.
pub fn run(opts: WorkerOptions, stop: Arc<AtomicBool>) -> Result<()> {
    let id: String = match &opts.args.id {
        Some(id) => id.to_string(),
        None => default_id()?.to_string(),
    };
    let mut opts = opts;
    std::fs::create_dir_all(&opts.dir).with_context(|| opts.dir.display().to_string())?;
    // Job files name unpacked parents by path; relative paths would be
    // taken from the job file's folder.
    opts.dir = std::fs::canonicalize(&opts.dir).with_context(|| opts.dir.display().to_string())?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let _endpoint = pedigree_monitor::Endpoint::serve(
        &opts.args.metrics,
        &pedigree_monitor::Identity {
            role: "worker",
            id: id.clone(),
            scope: ("pedigree_run", opts.args.run.to_string()),
        },
    )?;
    describe_gauges();
    let credentials = worker_credentials(&opts.args)?;
    let security = Security::of(
        opts.args.zenoh_config.as_deref(),
        credentials.as_ref(),
        &opts.args.run,
    );
    let zcfg = control::session_config(security, None, Some(&opts.args.connect))?;
    rt.block_on(async move {
        let keys = Keys::new(&opts.args.run);
        let what = format!("worker {id} → {}", opts.args.connect);
        let says = {
            let id = id.clone();
            move |text: &str| log(&id, text)
        };
        let link = Arc::new(Link::open(zcfg, &what, keys.clone(), &id, says).await?);
        let watcher = tokio::spawn(link.clone().watch());
        let cache = BlobStore::open(opts.dir.join("cache"))?;
        let resources = resources();
        if resources.cuda_devices == 0 {
            log(
                &id,
                &format!("{resources}: no CUDA device is visible, so learners run on the CPU and jobs that need a GPU go to other workers"),
            );
        } else {
            log(&id, &format!("{resources}"));
        }
        let mut w = Worker {
            opts,
            id,
            keys,
            link,
            cache,
            stop,
            progress: Arc::new(Mutex::new(None)),
            resources,
        };
        let publisher = w.spawn_progress();
        let result = w.main_loop().await;
        publisher.abort();
        watcher.abort();
        w.link.close().await;
        result
    })
}

/// The `# HELP` of the worker's metrics, which start at zero.
fn describe_gauges() {
    metrics::describe_gauge!("pedigree_worker_busy", "1 while the worker runs a job.");
    metrics::describe_gauge!(
        "pedigree_worker_job",
        "Id of the job it runs (or ran last)."
    );
    metrics::describe_gauge!(
        "pedigree_worker_job_iteration",
        "The job's last reported iteration."
    );
    metrics::describe_gauge!(
        "pedigree_worker_job_iterations",
        "The job's iteration budget."
    );
    metrics::describe_gauge!(
        "pedigree_worker_job_steps_per_second",
        "The job's env steps per second at its last report."
    );
    metrics::describe_counter!("pedigree_worker_jobs_done_total", "Attempts that finished.");
    metrics::describe_counter!(
        "pedigree_worker_attempts_failed_total",
        "Attempts that failed."
    );
    metrics::describe_counter!(
        "pedigree_worker_attempts_abandoned_total",
        "Attempts given back (the worker stopped, a full disk)."
    );
    metrics::gauge!("pedigree_worker_busy").set(0.0);
    for c in [
        "pedigree_worker_jobs_done_total",
        "pedigree_worker_attempts_failed_total",
        "pedigree_worker_attempts_abandoned_total",
    ] {
        metrics::counter!(c).absolute(0);
    }
}

/// Counts an attempt's end.
fn count_outcome(outcome: &Outcome) {
    let name = match outcome {
        Outcome::Trained { .. } | Outcome::Evaluated { .. } => "pedigree_worker_jobs_done_total",
        Outcome::Failed { .. } => "pedigree_worker_attempts_failed_total",
        Outcome::Abandoned { .. } => "pedigree_worker_attempts_abandoned_total",
    };
    metrics::counter!(name).increment(1);
}

/// `<host>-<pid>`, the host name made a [`Name`]: `node1.lab` → `node1-lab`
/// (a dotted host reads as one name), cut so the pid fits.
fn default_id() -> Result<Name> {
    let host: String = control::host_name()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .take(Name::MAX_LEN - 11)
        .collect();
    let host = host.trim_start_matches('-');
    let host = if host.is_empty() { "worker" } else { host };
    Name::new(format!("{host}-{}", std::process::id())).context("the default worker id")
}

/// The run's worker credentials when the endpoint is `tls/` and no zenoh
/// config of one's own is given.
fn worker_credentials(args: &WorkerArgs) -> Result<Option<Credentials>> {
    let tls = args.connect.starts_with("tls/");
    if args.zenoh_config.is_some() {
        return Ok(None);
    }
    if !tls {
        if let Some(dir) = &args.credentials {
            bail!(
                "--credentials {}: credentials are for a tls/ endpoint, and --connect is {}",
                dir.display(),
                args.connect
            );
        }
        return Ok(None);
    }
    let dir = args
        .credentials
        .clone()
        .unwrap_or_else(|| credentials::worker_dir(&Path::new("runs").join(&args.run)));
    Credentials::load(&dir, Role::Worker)
        .with_context(|| {
            format!(
                "{} needs run {}'s worker credentials: its manager makes them in <run folder>/{}/worker; copy that folder to this host and pass --credentials DIR",
                args.connect,
                args.run,
                credentials::FOLDER
            )
        })
        .map(Some)
}

impl Worker {
    fn spawn_progress(&self) -> tokio::task::JoinHandle<()> {
        let link = self.link.clone();
        let key = self.keys.progress(&self.id);
        let state = self.progress.clone();
        let every = Duration::from_secs_f64(self.opts.args.progress_s);
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(every).await;
                let msg = state.lock().unwrap().clone();
                if let Some(p) = msg {
                    let _ = link.session().put(&key, wire::encode(&p)).await;
                }
            }
        })
    }

    fn set_progress(&self, lease: &Lease, phase: Phase, iteration: u64, iterations: u64, sps: f64) {
        metrics::gauge!("pedigree_worker_busy").set(1.0);
        metrics::gauge!("pedigree_worker_job").set(lease.job.0 as f64);
        metrics::gauge!("pedigree_worker_job_iteration").set(iteration as f64);
        metrics::gauge!("pedigree_worker_job_iterations").set(iterations as f64);
        metrics::gauge!("pedigree_worker_job_steps_per_second").set(sps);
        *self.progress.lock().unwrap() = Some(Progress {
            worker: self.id.clone(),
            job: lease.job,
            attempt: lease.attempt,
            lease_key: lease.key,
            phase,
            iteration,
            iterations,
            steps_per_s: sps,
        });
    }

    async fn wait_for_manager(&self) -> Result<()> {
        let start = Instant::now();
        let mut said = false;
        loop {
            if self.stop.load(Ordering::Relaxed) {
                // The caller sees the flag and leaves.
                return Ok(());
            }
            if self.link.manager_alive().await? {
                if said {
                    log(
                        &self.id,
                        &format!(
                            "the manager answered after {:.1} s",
                            start.elapsed().as_secs_f64()
                        ),
                    );
                }
                return Ok(());
            }
            if start.elapsed().as_secs_f64() > self.opts.args.manager_timeout_s {
                bail!(
                    "no manager of run {} answered at {} for {:.0} s{}",
                    self.opts.args.run,
                    self.opts.args.connect,
                    self.opts.args.manager_timeout_s,
                    if self.opts.args.connect.starts_with("tcp/") {
                        " (a manager with control.auth = \"run\", the default, listens on tls/)"
                    } else {
                        ""
                    }
                );
            }
            if !said {
                log(
                    &self.id,
                    &format!("waiting for the manager at {}", self.opts.args.connect),
                );
                said = true;
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    }

    /// One query with one reply ([`Link::ask`]).
    async fn ask(&self, key: &str, payload: Vec<u8>, timeout: Duration) -> Result<Option<Vec<u8>>> {
        self.link.ask(key, payload, timeout).await
    }

    async fn main_loop(&mut self) -> Result<()> {
        let mut done = 0usize;
        loop {
            if self.stop.load(Ordering::Relaxed) {
                log(&self.id, "stopping (signal)");
                return Ok(());
            }
            self.wait_for_manager().await?;
            if self.stop.load(Ordering::Relaxed) {
                continue;
            }
            let req = ClaimRequest {
                worker: self.id.clone(),
                host: control::host_name(),
                session: self.link.session_id().to_string(),
                resources: self.resources,
            };
            let asked = Instant::now();
            let Some(bytes) = self
                .ask(
                    &self.keys.claim(),
                    wire::encode(&req),
                    Duration::from_secs(10),
                )
                .await?
            else {
                continue;
            };
            let claim_ms = asked.elapsed().as_secs_f64() * 1e3;
            match wire::decode::<ClaimReply>(&bytes, MAX_CONTROL_BYTES) {
                Err(e) => log(&self.id, &format!("dropped a malformed claim reply: {e}")),
                Ok(ClaimReply::Done) => {
                    log(&self.id, "the run is complete");
                    return Ok(());
                }
                Ok(ClaimReply::Wait { retry_s }) => {
                    tokio::time::sleep(Duration::from_secs_f64(retry_s.clamp(0.1, 30.0))).await;
                }
                Ok(ClaimReply::Job { lease, spec }) => {
                    log(
                        &self.id,
                        &format!(
                            "job {} ({}) attempt {} (claimed in {claim_ms:.1} ms)",
                            lease.job,
                            spec.kind(),
                            lease.attempt
                        ),
                    );
                    self.set_progress(&lease, Phase::Fetch, 0, 0, 0.0);
                    let mut disk_full = None;
                    let outcome = match self.execute(&lease, &spec).await {
                        Ok(o) => o,
                        Err(_) if self.stop.load(Ordering::Relaxed) => {
                            log(
                                &self.id,
                                &format!("giving job {} back (stopped)", lease.job),
                            );
                            Outcome::Abandoned {
                                reason: "its worker was stopped".into(),
                            }
                        }
                        Err(e) => match disk::full_disk_hint(&self.opts.dir, &format!("{e:#}")) {
                            // Not the job's fault: give it back uncounted, and
                            // stop rather than fail every job after it.
                            Some(hint) => {
                                log(&self.id, &format!("giving job {} back: {e:#}", lease.job));
                                disk_full = Some(hint.clone());
                                Outcome::Abandoned { reason: hint }
                            }
                            None => {
                                log(&self.id, &format!("job {} failed: {e:#}", lease.job));
                                Outcome::Failed {
                                    reason: format!("{e:#}"),
                                }
                            }
                        },
                    };
                    count_outcome(&outcome);
                    self.send_report(&lease, outcome).await?;
                    if let Some(hint) = disk_full {
                        bail!("stopping: {hint}");
                    }
                    *self.progress.lock().unwrap() = None;
                    metrics::gauge!("pedigree_worker_busy").set(0.0);
                    if let Some(dir) = &self.opts.args.metrics.metrics_targets {
                        // What a killed launcher's graph could not remove.
                        pedigree_monitor::prune_dead_targets(dir);
                    }
                    if self.stop.load(Ordering::Relaxed) {
                        log(&self.id, "stopping (signal)");
                        return Ok(());
                    }
                    done += 1;
                    if self.opts.args.max_jobs.is_some_and(|m| done >= m) {
                        log(&self.id, &format!("{done} job(s) done (--max-jobs)"));
                        return Ok(());
                    }
                }
            }
        }
    }

    async fn send_report(&self, lease: &Lease, outcome: Outcome) -> Result<()> {
        let report = JobReport {
            worker: self.id.clone(),
            lease: lease.clone(),
            outcome,
        };
        // The manager may be restarting: keep trying while the lease could
        // still be honoured.
        let patience = Instant::now();
        loop {
            if let Some(bytes) = self
                .ask(
                    &self.keys.report(),
                    wire::encode(&report),
                    Duration::from_secs(20),
                )
                .await?
            {
                match wire::decode::<Ack>(&bytes, MAX_CONTROL_BYTES) {
                    Ok(Ack::Accepted) => return Ok(()),
                    Ok(Ack::Refused(why)) => {
                        log(
                            &self.id,
                            &format!("the manager refused job {}'s result: {why}", lease.job),
                        );
                        return Ok(());
                    }
                    Err(e) => log(&self.id, &format!("malformed ack: {e}")),
                }
            }
            if patience.elapsed().as_secs_f64() > self.opts.args.manager_timeout_s {
                log(
                    &self.id,
                    &format!("gave up reporting job {}: no manager", lease.job),
                );
                return Ok(());
            }
            if self.stop.load(Ordering::Relaxed) {
                // One try only: the lease expires on its own otherwise.
                return Ok(());
            }
            let _ = self.wait_for_manager().await;
        }
    }

    /// A verified copy of blob `sha`: from the cache, else from the manager.
    async fn fetch(&self, sha: &str) -> Result<Vec<u8>> {
        match self.cache.get(sha) {
            Ok(b) => return Ok(b),
            Err(BlobError::Missing { .. }) => {}
            Err(e @ BlobError::Corrupt { .. }) => {
                log(
                    &self.id,
                    &format!("refusing cached {e}; fetching a good copy from the manager"),
                );
                self.cache.quarantine(sha)?;
            }
            Err(e) => return Err(e.into()),
        }
        // A manager that is restarting or a link that is down is waited
        // for, as an upload waits; a corrupt copy is fetched once more.
        let patience = Instant::now();
        let mut corrupt = 0;
        loop {
            let started = Instant::now();
            let Some(bytes) = self
                .ask(&self.keys.blob(sha), Vec::new(), Duration::from_secs(120))
                .await?
            else {
                if self.stop.load(Ordering::Relaxed)
                    || patience.elapsed().as_secs_f64() > self.opts.args.manager_timeout_s
                {
                    bail!("blob {sha}: the manager did not answer");
                }
                self.wait_for_manager().await?;
                continue;
            };
            let took = started.elapsed();
            match wire::decode::<BlobReply>(&bytes, MAX_BLOB_BYTES)? {
                BlobReply::Missing(why) => bail!("parent blob {sha}: {why}"),
                BlobReply::Found(b) => {
                    let got = sha256_hex(&b);
                    if got == sha {
                        log(&self.id, &transfer("fetched", sha, b.len(), took));
                        self.cache.put(&b)?;
                        return Ok(b);
                    }
                    corrupt += 1;
                    log(
                        &self.id,
                        &format!("refusing blob {sha} from the manager: its bytes hash to {got} (try {corrupt} of 2)"),
                    );
                    if corrupt == 2 {
                        bail!("blob {sha} arrived corrupt twice (sha256 mismatch)");
                    }
                }
            }
        }
    }

    async fn unpacked(&self, sha: &str) -> Result<PathBuf> {
        let bytes = self.fetch(sha).await?;
        blob::unpack_checkpoint(&bytes, &self.opts.dir.join("parents").join(sha))
            .with_context(|| format!("unpacking blob {sha}"))
    }

    async fn execute(&self, lease: &Lease, spec: &JobSpec) -> Result<Outcome> {
        match spec {
            JobSpec::Train { train, eval } => self.train(lease, train, eval).await,
            JobSpec::Evaluate(eval) => {
                let mut scores = Vec::new();
                for (i, s) in eval.species.iter().enumerate() {
                    self.set_progress(lease, Phase::Eval, i as u64, eval.species.len() as u64, 0.0);
                    let manifest = self.unpacked(&s.blob).await?;
                    scores.extend(self.evaluate(lease, &manifest, s.id, eval).await?);
                }
                Ok(Outcome::Evaluated { scores })
            }
        }
    }

    /// `pedigree ipc clean --job NAME` after an attempt whose launcher did
    /// not end cleanly (see [`clean_job_services`]).
    async fn clean_job_services(&self, job: &Name, log: &Path) {
        let (binary, job, log) = (self.opts.binary.clone(), job.clone(), log.to_path_buf());
        let _ = tokio::task::spawn_blocking(move || clean_job_services(&binary, &job, &log)).await;
    }

    fn job_dir(&self, lease: &Lease) -> PathBuf {
        self.opts
            .dir
            .join("jobs")
            .join(format!("j{}a{}", lease.job, lease.attempt))
    }

    /// The learner's `--device` for `train` on this worker.
    fn learner_device(&self, train: &TrainSpec) -> Result<&'static str> {
        train
            .learner_device
            .on(self.resources.cuda_devices)
            .ok_or_else(|| {
                anyhow!(
                    "the job needs a CUDA learner (jobs.learner_device = \"cuda\") and this worker has no CUDA device"
                )
            })
    }

    async fn train(&self, lease: &Lease, train: &TrainSpec, eval: &EvalSpec) -> Result<Outcome> {
        let mut job = TrainConfig::from_toml_str(&train.job_toml, "<the job from the manager>")
            .context("the job's TOML from the manager")?;
        if job.experts.len() != train.parents.len() {
            bail!(
                "the job names {} experts but {} parents",
                job.experts.len(),
                train.parents.len()
            );
        }
        // Expert i is parent i; each blob is fetched, checked and unpacked.
        for (e, p) in job.experts.iter_mut().zip(&train.parents) {
            e.checkpoint = CheckpointRef::Path(self.unpacked(&p.species.blob).await?);
        }
        // A warm start names a parent's blob (jobs queued by builds before
        // `CheckpointRef` name it as a bare path).
        let warm_start = match &job.init_from {
            Some(CheckpointRef::Blob { blob }) => Some(blob.clone()),
            Some(CheckpointRef::Path(p)) if blob::is_sha256(&p.to_string_lossy()) => {
                Some(p.to_string_lossy().into_owned())
            }
            _ => None,
        };
        if let Some(sha) = warm_start {
            if !blob::is_sha256(&sha) {
                bail!("init_from `{sha}` is not a blob sha256");
            }
            job.init_from = Some(CheckpointRef::Path(self.unpacked(&sha).await?));
        }
        let iterations = job.budget.iterations;
        let dir = self.job_dir(lease);
        std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
        let job_file = dir.join(format!("{}.toml", train.name));
        let text =
            toml::to_string(&job).with_context(|| format!("writing {}", job_file.display()))?;
        std::fs::write(&job_file, text).with_context(|| job_file.display().to_string())?;
        // Unique on the host: two runs' workers may share it.
        let job_name = self
            .opts
            .args
            .run
            .with_suffix(&format!("-j{}a{}", lease.job, lease.attempt))?;
        let log_path = dir.join("launch.log");
        let started = Instant::now();
        let launch = LaunchArgs {
            config: job_file.clone(),
            job: Some(job_name.clone()),
            out: dir.clone(),
            run: RunArgs {
                device: self.learner_device(train)?.into(),
                ..RunArgs::default()
            },
            metrics: self.opts.args.metrics.clone(),
        };
        let mut child = spawn_logged(
            Command::new(&self.opts.binary).args(launch.argv()),
            &log_path,
            libc::SIGTERM,
        )?;
        // Where the launcher puts the learner's run.
        let run_dir = RunFolder::of_graph_job(&dir, &train.name, &job_name);
        let metrics = run_dir.metrics_csv();
        let status = loop {
            if let Some(status) = child.try_wait()? {
                break status;
            }
            if self.stop.load(Ordering::Relaxed) {
                terminate(&child);
                let _ = child.wait();
                self.clean_job_services(&job_name, &log_path).await;
                bail!("the worker was stopped");
            }
            let (it, sps) = last_iteration(&metrics).unwrap_or((0, 0.0));
            self.set_progress(lease, Phase::Train, it, iterations, sps);
            tokio::time::sleep(Duration::from_millis(500)).await;
        };
        let train_s = started.elapsed().as_secs_f64();
        if !status.success() {
            // A launcher that crashed or was killed left its graph's
            // services behind; a launcher that exited cleaned them itself.
            self.clean_job_services(&job_name, &log_path).await;
            bail!(
                "pedigree launch exited with {status}; the end of {}:\n{}",
                log_path.display(),
                tail(&log_path, 12)
            );
        }
        let ckpt = run_dir.latest_checkpoint();
        let manifest =
            pedigree_learn::checkpoint::read_manifest(&ckpt).context("the trained checkpoint")?;
        let done = manifest.provenance.iteration;
        self.set_progress(lease, Phase::Eval, done, iterations, 0.0);
        let scoring = Instant::now();
        let scores = self
            .evaluate(lease, &ckpt, SpeciesId::PRODUCT, eval)
            .await?;
        let along = self
            .evaluate_along(lease, &run_dir.checkpoints(), train, eval)
            .await?;
        let eval_s = scoring.elapsed().as_secs_f64();
        self.set_progress(lease, Phase::Upload, done, iterations, 0.0);
        // The log first: a result names only blobs the manager holds.
        let log = match std::fs::read(&metrics) {
            Ok(bytes) => Some(self.upload(BlobKind::TrainingLog, bytes).await?),
            Err(e) => {
                log(
                    &self.id,
                    &format!("no training log to upload ({}: {e})", metrics.display()),
                );
                None
            }
        };
        let sha = self
            .upload(BlobKind::Checkpoint, blob::pack_checkpoint(&ckpt)?)
            .await?;
        Ok(Outcome::Trained {
            blob: sha,
            iterations: manifest.provenance.iteration,
            env_steps: manifest.provenance.env_steps,
            train_s,
            eval_s,
            log,
            scores,
            along,
        })
    }

    /// Caches and uploads one blob, waiting for a manager that is
    /// restarting (a trained checkpoint is too dear to drop); returns its sha.
    async fn upload(&self, kind: BlobKind, bytes: Vec<u8>) -> Result<String> {
        let sha = self.cache.put(&bytes)?;
        let up = Upload {
            kind,
            sha256: sha.clone(),
            bytes,
        };
        let patience = Instant::now();
        let reply = loop {
            let bytes = wire::encode(&up);
            let started = Instant::now();
            if let Some(r) = self
                .ask(&self.keys.upload(), bytes, Duration::from_secs(120))
                .await?
            {
                log(
                    &self.id,
                    &transfer("uploaded", &sha, up.bytes.len(), started.elapsed()),
                );
                break r;
            }
            if self.stop.load(Ordering::Relaxed)
                || patience.elapsed().as_secs_f64() > self.opts.args.manager_timeout_s
            {
                bail!("upload of {sha}: the manager did not answer");
            }
            self.wait_for_manager().await?;
        };
        match wire::decode::<Ack>(&reply, MAX_CONTROL_BYTES)? {
            Ack::Accepted => Ok(sha),
            Ack::Refused(why) => bail!("the manager refused the {kind:?} upload: {why}"),
        }
    }

    /// Scores one checkpoint with `pedigree eval` on the spec's terrains.
    async fn evaluate(
        &self,
        lease: &Lease,
        manifest: &Path,
        species: SpeciesId,
        eval: &EvalSpec,
    ) -> Result<Vec<Score>> {
        let ladder = Ladder {
            tag: species.to_string(),
            terrains: &eval.terrains,
            rungs: eval.rungs,
            envs_per_rung: eval.envs_per_rung,
            actions: if eval.stochastic {
                Actions::Sampled
            } else {
                Actions::Both
            },
        };
        self.score_on(lease, manifest, species, eval, &ladder).await
    }

    /// Scores the checkpoints along a finished run that `eval.along` asks
    /// for, on its training terrains, with the headline's actions alone.
    async fn evaluate_along(
        &self,
        lease: &Lease,
        checkpoints: &Path,
        train: &TrainSpec,
        eval: &EvalSpec,
    ) -> Result<Vec<AlongPoint>> {
        if eval.along.is_off() {
            return Ok(Vec::new());
        }
        let terrains: Vec<TerrainRef> = eval
            .terrains
            .iter()
            .filter(|t| train.terrains.iter().any(|x| x.id == t.id))
            .cloned()
            .collect();
        let mut points = Vec::new();
        for (iteration, manifest) in along_checkpoints(checkpoints, eval.along.checkpoints)? {
            let env_steps = pedigree_learn::checkpoint::read_manifest(&manifest)
                .with_context(|| format!("checkpoint along the way {}", manifest.display()))?
                .provenance
                .env_steps;
            let ladder = Ladder {
                tag: format!("along-{iteration}"),
                terrains: &terrains,
                rungs: eval.along.rungs,
                envs_per_rung: eval.along.envs_per_rung,
                actions: if eval.stochastic {
                    Actions::Sampled
                } else {
                    Actions::Mean
                },
            };
            let scores = self
                .score_on(lease, &manifest, SpeciesId::PRODUCT, eval, &ladder)
                .await?;
            points.push(AlongPoint {
                iteration,
                env_steps,
                scores: scores.iter().map(|s| (s.terrain, s.score)).collect(),
            });
        }
        Ok(points)
    }

    /// Scores one checkpoint with `pedigree eval` on `ladder`.
    async fn score_on(
        &self,
        lease: &Lease,
        manifest: &Path,
        species: SpeciesId,
        eval: &EvalSpec,
        ladder: &Ladder<'_>,
    ) -> Result<Vec<Score>> {
        let dir = self.job_dir(lease);
        std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
        let mut env: toml::Table = toml::from_str(&eval.env_toml).context("the job's env TOML")?;
        let terrains: Vec<toml::Value> = ladder
            .terrains
            .iter()
            .map(|t| toml::Value::try_from(t.genome))
            .collect::<Result<_, _>>()?;
        env.insert("terrains".into(), toml::Value::Array(terrains));
        let tag = &ladder.tag;
        let env_file = dir.join(format!("eval-env-{tag}.toml"));
        let text =
            toml::to_string(&env).with_context(|| format!("writing {}", env_file.display()))?;
        std::fs::write(&env_file, text).with_context(|| env_file.display().to_string())?;
        let log_path = dir.join(format!("eval-{tag}.log"));
        let out_path = dir.join(format!("eval-{tag}.json"));
        let args = EvalArgs {
            env: Some(env_file),
            rungs: ladder.rungs,
            envs_per_rung: ladder.envs_per_rung,
            max_distance: eval.max_distance,
            seed: eval.seed,
            json: true,
            out: Some(out_path.clone()),
            actions: ladder.actions,
            ..EvalArgs::new(manifest)
        };
        let mut cmd = Command::new(&self.opts.binary);
        cmd.args(args.argv());
        let mut child = spawn_logged(&mut cmd, &log_path, libc::SIGKILL)?;
        let status = loop {
            if let Some(s) = child.try_wait()? {
                break s;
            }
            if self.stop.load(Ordering::Relaxed) {
                let _ = child.kill();
                bail!("the worker was stopped");
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        if !status.success() {
            bail!(
                "pedigree eval exited with {status}; the end of {}:\n{}",
                log_path.display(),
                tail(&log_path, 12)
            );
        }
        let rows = EvalReport::read(&out_path)
            .map_err(anyhow::Error::msg)?
            .terrains;
        if rows.len() != ladder.terrains.len() {
            bail!(
                "{}: {} terrain rows for {} terrains",
                out_path.display(),
                rows.len(),
                ladder.terrains.len()
            );
        }
        Ok(ladder
            .terrains
            .iter()
            .zip(rows)
            .map(|(t, TerrainReport { headline: r, .. })| Score {
                species,
                terrain: t.id,
                score: r.score,
                sampled: r.sampled,
                treats_per_episode: r.treats_per_episode,
                episodes: r.episodes,
            })
            .collect())
    }
}

/// One ladder a checkpoint is scored on.
struct Ladder<'a> {
    /// Names the eval's files in the job folder (`eval-<tag>.json`).
    tag: String,
    terrains: &'a [TerrainRef],
    rungs: usize,
    envs_per_rung: usize,
    actions: Actions,
}

/// The checkpoints of a finished run's `checkpoints/` folder to score along
/// the way: for each of `count` even shares of the last iteration, the
/// written checkpoint nearest to it (never the last one, which the full
/// ladder scores), each once, oldest first.
fn along_checkpoints(dir: &Path, count: usize) -> Result<Vec<(u64, PathBuf)>> {
    let written = pedigree_learn::folder::written_checkpoints(dir)
        .with_context(|| dir.display().to_string())?;
    Ok(pick_along(&written, count))
}

/// [`along_checkpoints`]'s choice among `written` (sorted by iteration).
fn pick_along(written: &[(u64, PathBuf)], count: usize) -> Vec<(u64, PathBuf)> {
    let Some(&(last, _)) = written.last() else {
        return Vec::new();
    };
    let earlier = &written[..written.len() - 1];
    let mut out: Vec<(u64, PathBuf)> = Vec::new();
    for k in 1..=count {
        let want = last as f64 * k as f64 / (count + 1) as f64;
        let nearest = earlier.iter().min_by(|a, b| {
            (a.0 as f64 - want)
                .abs()
                .total_cmp(&(b.0 as f64 - want).abs())
        });
        if let Some(c) = nearest {
            if !out.iter().any(|o| o.0 == c.0) {
                out.push(c.clone());
            }
        }
    }
    out.sort();
    out
}

/// A blob transfer's log line: `fetched blob 1a2b3c4d (1.23 MB) in 0.045 s:
/// 27.3 MB/s` (the cluster tests read the rate from it).
fn transfer(what: &str, sha: &str, bytes: usize, took: Duration) -> String {
    let mb = bytes as f64 / 1e6;
    format!(
        "{what} blob {} ({mb:.3} MB) in {:.3} s: {:.2} MB/s",
        &sha[..sha.len().min(8)],
        took.as_secs_f64(),
        mb / took.as_secs_f64().max(1e-9)
    )
}

/// The iteration and env steps/s of the last row of a learner's metrics.csv.
fn last_iteration(path: &Path) -> Option<(u64, f64)> {
    let m = Metrics::read_last(path)?;
    let iteration = *m.column(column::ITERATION)?.last()?;
    let steps = m
        .column(column::STEPS_PER_S)
        .and_then(|v| v.last().copied())
        .filter(|x| x.is_finite())
        .unwrap_or(0.0);
    Some((iteration as u64, steps))
}

fn tail_text(path: &Path, bytes: u64) -> Option<String> {
    let mut f = std::fs::File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(bytes))).ok()?;
    let mut s = String::new();
    f.read_to_string(&mut s).ok()?;
    Some(s)
}

/// The last `n` lines of a log file.
fn tail(path: &Path, n: usize) -> String {
    let text = tail_text(path, 16 * 1024).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// How long a worker waits for a dead launcher's children to stop before
/// it gives up cleaning their services (they clean their own on a normal
/// exit; what one killed after that leaves stays until `pedigree ipc
/// clean --job` runs again).
const CLEAN_WAIT_S: f64 = 10.0;

/// Runs `pedigree ipc clean --job JOB` and appends what it said to `log`:
/// removes the job's iceoryx2 services that no live process uses, waiting
/// for processes still stopping. A failure is only reported there.
fn clean_job_services(binary: &Path, job: &Name, log: &Path) {
    let clean = IpcCleanArgs {
        job: Some(job.clone()),
        wait_s: CLEAN_WAIT_S,
    };
    let said = match Command::new(binary).arg("ipc").args(clean.argv()).output() {
        Ok(out) => format!(
            "worker: `pedigree ipc clean --job {job}`{}: {} {}",
            if out.status.success() { "" } else { " failed" },
            String::from_utf8_lossy(&out.stdout).trim(),
            String::from_utf8_lossy(&out.stderr).trim()
        ),
        Err(e) => format!("worker: could not run `pedigree ipc clean --job {job}`: {e}"),
    };
    if let Ok(mut f) = std::fs::File::options().append(true).open(log) {
        use std::io::Write as _;
        let _ = writeln!(f, "{said}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn written(iterations: &[u64]) -> Vec<(u64, PathBuf)> {
        iterations
            .iter()
            .map(|&i| (i, PathBuf::from(format!("ckpt_{i:06}.json"))))
            .collect()
    }

    fn picked(iterations: &[u64], count: usize) -> Vec<u64> {
        pick_along(&written(iterations), count)
            .into_iter()
            .map(|p| p.0)
            .collect()
    }

    #[test]
    fn checkpoints_along_the_way_are_the_nearest_to_even_shares_and_never_the_last() {
        // Every 50 of 400: shares 100, 200, 300.
        assert_eq!(
            picked(&[50, 100, 150, 200, 250, 300, 350, 400], 3),
            [100, 200, 300]
        );
        // Fewer written than asked: each once, and not the last.
        assert_eq!(picked(&[100, 200], 3), [100]);
        assert!(picked(&[400], 3).is_empty());
        assert!(picked(&[], 3).is_empty());
        assert!(picked(&[100, 200, 300], 0).is_empty());
    }

    #[test]
    fn the_folder_is_read_by_checkpoint_file_name_alone() {
        let dir = std::env::temp_dir().join(format!("pedigree-along-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for name in [
            "ckpt_000100.json",
            "ckpt_000100.safetensors",
            "ckpt_000200.json",
            "ckpt_000300.json",
            "ckpt_000400.json",
            "latest.json",
            "notes.json",
        ] {
            std::fs::write(dir.join(name), "{}").unwrap();
        }
        let got = along_checkpoints(&dir, 1).unwrap();
        assert_eq!(got, vec![(200, dir.join("ckpt_000200.json"))]);
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(along_checkpoints(&dir, 1).is_err());
    }
}
