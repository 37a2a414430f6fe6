//! `pedigree evolve`: the main job — a manager and N workers as separate
//! processes over zenoh (local children on loopback by default, or a Slurm
//! array job with `--slurm`), with a live display read from the store
//! (generation, each worker's job and env steps/s, Slurm's task states).

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::credentials;
use crate::proc::{spawn_logged, terminate};
use crate::slurm;
use crate::snapshot::Snapshot;
use pedigree_evo::config::{ClusterConfig, ClusterEngine, ControlAuth, EvolveConfig};
use pedigree_evo::records::JobState;
use pedigree_learn::folder_lock::FolderLock;
use pedigree_proto::commands::{Command as _, ManagerArgs, WorkerArgs, DEFAULT_MANAGER_TIMEOUT_S};
use pedigree_proto::Name;

use crate::store::{self, Store};

/// What `pedigree evolve` / `sweep` is told.
#[derive(Debug, Clone)]
pub struct EvolveOptions {
    /// The manager to start: its config and run folder (`--listen` is
    /// filled in from the config when not given).
    pub manager: ManagerArgs,
    /// Override of the config's `workers`.
    pub workers: Option<usize>,
    /// Where the workers run (the config's `[cluster]` with the command
    /// line's overrides).
    pub cluster: ClusterConfig,
    /// The `pedigree` binary.
    pub binary: PathBuf,
    /// `evolve` or `sweep`, for the display and the log lines.
    pub what: &'static str,
}

/// How long a starting evolve waits for the run's previous manager to stop.
const PREVIOUS_MANAGER_WAIT: Duration = Duration::from_secs(30);

fn spawn(binary: &Path, args: &[OsString], log: &Path) -> Result<Child> {
    spawn_logged(Command::new(binary).args(args), log, libc::SIGTERM)
}

/// Runs the manager of the run of `cfg` and its workers (local processes,
/// or a Slurm array job); returns the manager's exit code.
pub fn run(cfg: &EvolveConfig, opts: &EvolveOptions, stop: Arc<AtomicBool>) -> Result<i32> {
    let what = opts.what;
    let count = opts.workers.unwrap_or(cfg.workers).max(1);
    let listen = opts
        .manager
        .listen
        .clone()
        .unwrap_or_else(|| cfg.control.listen.clone());
    let dir = std::path::absolute(opts.manager.out.join(&cfg.name))
        .with_context(|| opts.manager.out.display().to_string())?;
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| logs.display().to_string())?;
    cfg.control.check_listen(&listen).context("--listen")?;
    opts.cluster.validate()?;
    // Held for the whole run: it is what makes any Slurm array recorded
    // for the run, and still alive, a leftover of an evolve that was killed.
    let _lock = FolderLock::acquire(&dir, "evolve", Duration::ZERO)?;
    // Else a resume after SIGKILL would run the old array's workers beside
    // the new ones (or beside local workers, when it resumes without Slurm).
    slurm::cancel_leftovers(&dir, what);
    // Made before anyone starts, so the workers find them.
    let credentials = (cfg.control.zenoh_config.is_none() && cfg.control.auth == ControlAuth::Run)
        .then(|| credentials::ensure(&dir, &cfg.name).map(|_| credentials::worker_dir(&dir)))
        .transpose()?;
    let manager_args = ManagerArgs {
        listen: Some(listen.clone()),
        ..opts.manager.clone()
    };
    // The manager of a killed evolve got SIGTERM from its parent's death and
    // may still be stopping when the same command is run again: let it.
    drop(FolderLock::acquire(&dir, "manager", PREVIOUS_MANAGER_WAIT)?);
    // The config's validation checked it by the same rule.
    let run = Name::new(cfg.name.as_str()).context("the config's name")?;
    let mut manager = spawn(
        &opts.binary,
        &manager_args.argv(),
        &logs.join("manager.log"),
    )?;
    let worker_args = |connect: String, id: Option<Name>| WorkerArgs {
        run: run.clone(),
        connect,
        credentials: credentials.clone(),
        // Absolute: a Slurm task starts in the run folder, not here.
        zenoh_config: cfg
            .control
            .zenoh_config
            .as_ref()
            .map(|z| std::path::absolute(z).unwrap_or_else(|_| z.clone())),
        dir: id.as_ref().map(|id| dir.join("workers").join(id)),
        id,
        max_jobs: None,
        manager_timeout_s: DEFAULT_MANAGER_TIMEOUT_S,
        progress_s: cfg.jobs.progress_s,
        metrics: opts.manager.metrics.clone(),
    };
    let mut workers = match opts.cluster.engine {
        ClusterEngine::Local => {
            let mut children = Vec::new();
            for i in 0..count {
                let id = Name::new(format!("w{i}"))?;
                let args = worker_args(listen.clone(), Some(id.clone()));
                let log = logs.join(format!("worker-{id}.log"));
                match spawn(&opts.binary, &args.argv(), &log) {
                    Ok(child) => children.push((id.to_string(), child)),
                    Err(e) => {
                        terminate(&manager);
                        return Err(e);
                    }
                }
            }
            eprintln!(
                "{what}: run {} in {} — manager + {count} worker(s) on {listen}; logs in {}",
                cfg.name,
                dir.display(),
                logs.display()
            );
            Workers::Local(children)
        }
        ClusterEngine::Slurm => {
            let connect = opts
                .cluster
                .connect
                .clone()
                .unwrap_or_else(|| slurm::connect_endpoint(&listen));
            if slurm::is_loopback(&connect) {
                eprintln!(
                    "{what}: note: workers dial {connect}, which only reaches a worker on this host; for a cluster, listen on an address its nodes reach (--listen tls/0.0.0.0:7447)"
                );
            }
            let args = worker_args(connect.clone(), None);
            let submission = match slurm::submit(&opts.cluster, count, &dir, &opts.binary, &args) {
                Ok(s) => s,
                Err(e) => {
                    terminate(&manager);
                    let _ = manager.wait();
                    return Err(e.context("submitting the workers to Slurm"));
                }
            };
            eprintln!(
                "{what}: run {} in {} — manager on {listen}; {count} worker(s) submitted to Slurm as array job {} (dialling {connect}); logs in {}",
                cfg.name,
                dir.display(),
                submission.job_id,
                logs.display()
            );
            Workers::Slurm(SlurmWorkers::new(submission))
        }
    };
    let display = Display::new(cfg, workers.labels(), what);
    let db = store::store_path(&dir);
    let mut stopping_since: Option<Instant> = None;
    let mut workers_gone_since: Option<Instant> = None;
    let mut complete = false;
    let mut workers_failed = false;
    let code = loop {
        if let Some(status) = manager.try_wait()? {
            break status.code().unwrap_or(1);
        }
        workers.refresh();
        let workers_gone = workers.all_gone();
        if stop.load(Ordering::Relaxed) && stopping_since.is_none() {
            stopping_since = Some(Instant::now());
            eprintln!("{what}: stopping; the run resumes with the same command");
            // Workers first, so they can give their jobs back to the manager.
            workers.stop(what);
        }
        if let Some(since) = stopping_since {
            if workers_gone || since.elapsed() > workers.stop_grace() {
                terminate(&manager);
            }
        }
        if let Ok(store) = Store::open_read_only(&db) {
            if let Ok(snap) = Snapshot::read(&store) {
                complete = snap.complete;
                display.update(&snap, &workers);
            }
        }
        // A manager with no worker left would wait forever (a full disk
        // stops every worker, so can a bug): stop it and say why.
        if stopping_since.is_none() && workers_gone && !complete {
            let since = *workers_gone_since.get_or_insert_with(Instant::now);
            if since.elapsed() > Duration::from_secs(5) {
                eprintln!(
                    "{what}: every worker exited before the run was complete; stopping the manager (the run resumes with the same command)"
                );
                for (label, log) in workers.logs(&logs) {
                    let text = std::fs::read_to_string(&log).unwrap_or_default();
                    eprintln!("  worker {label}: {}", error_of(&text).trim_end());
                }
                workers_failed = true;
                stopping_since = Some(Instant::now());
                terminate(&manager);
            }
        }
        std::thread::sleep(Duration::from_millis(500));
    };
    if let Ok(store) = Store::open_read_only(&db) {
        if let Ok(snap) = Snapshot::read(&store) {
            display.update(&snap, &workers);
        }
    }
    display.finish();
    // Workers leave on `Done`; give them a moment, then stop the rest.
    workers.finish(what, Instant::now() + Duration::from_secs(20));
    if let Some(dir) = &opts.manager.metrics.metrics_targets {
        // What a killed manager, worker or job process could not remove.
        pedigree_monitor::prune_dead_targets(dir);
    }
    if code == 0 {
        if let Ok(store) = Store::open_read_only(&db) {
            if let Ok(snap) = Snapshot::read(&store) {
                eprint!("{}", crate::snapshot::status_text(&snap));
                if snap.complete {
                    eprintln!("{what}: report in {}", dir.join("report").display());
                }
            }
        }
    } else {
        let log = logs.join("manager.log");
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        eprintln!(
            "{what}: the manager exited with status {code}; from {}:\n{}",
            log.display(),
            error_of(&text)
        );
    }
    if code != 0 || workers_failed {
        // The log may not hold the reason when its own disk is full.
        let text = std::fs::read_to_string(logs.join("manager.log")).unwrap_or_default();
        if let Some(hint) = crate::disk::full_disk_hint(&dir, &text) {
            eprintln!("{what}: {hint}");
        }
    }
    Ok(if code == 0 && workers_failed { 1 } else { code })
}

/// The run's workers, wherever they were placed.
enum Workers {
    /// Child processes, by worker id.
    Local(Vec<(String, Child)>),
    /// A Slurm array job.
    Slurm(SlurmWorkers),
}

/// A Slurm array job of workers as `squeue` last showed it.
struct SlurmWorkers {
    submission: slurm::Submission,
    /// Its live tasks at the last good query.
    tasks: Vec<slurm::Task>,
    /// Why the last query failed, if it did.
    error: Option<String>,
    /// When `squeue` was last asked (it is asked every 2 s at most).
    asked: Option<Instant>,
    /// `scancel` was sent.
    cancelled: bool,
}

impl SlurmWorkers {
    fn new(submission: slurm::Submission) -> SlurmWorkers {
        SlurmWorkers {
            submission,
            tasks: Vec::new(),
            error: None,
            asked: None,
            cancelled: false,
        }
    }

    fn query(&mut self) {
        self.asked = Some(Instant::now());
        match slurm::tasks(&self.submission.job_id) {
            Ok(t) => {
                self.tasks = t;
                self.error = None;
            }
            Err(e) => self.error = Some(format!("{e:#}")),
        }
    }

    fn cancel(&mut self, what: &str) {
        self.cancelled = true;
        if let Err(e) = slurm::cancel(&self.submission.job_id) {
            eprintln!(
                "{what}: cancelling Slurm job {}: {e:#}",
                self.submission.job_id
            );
        }
    }
}

impl Workers {
    /// (label for the display, worker id) of each worker.
    fn labels(&self) -> Vec<(String, String)> {
        match self {
            Workers::Local(children) => children
                .iter()
                .map(|(id, _)| (id.clone(), id.clone()))
                .collect(),
            Workers::Slurm(s) => (0..s.submission.workers)
                .map(|i| {
                    let task = format!("{}_{i}", s.submission.job_id);
                    (task.clone(), slurm::worker_id(&task))
                })
                .collect(),
        }
    }

    /// Asks Slurm how its tasks are, now and then.
    fn refresh(&mut self) {
        if let Workers::Slurm(s) = self {
            if s.asked.is_none_or(|t| t.elapsed() > Duration::from_secs(2)) {
                s.query();
            }
        }
    }

    /// True when no worker is left (and Slurm said so, not failed to say).
    fn all_gone(&mut self) -> bool {
        match self {
            Workers::Local(children) => children
                .iter_mut()
                .all(|(_, c)| c.try_wait().ok().flatten().is_some()),
            Workers::Slurm(s) => s.asked.is_some() && s.error.is_none() && s.tasks.is_empty(),
        }
    }

    /// Where worker `id` is, for the display: Slurm's state of its task.
    fn placement(&self, id: &str) -> Option<String> {
        let Workers::Slurm(s) = self else {
            return None;
        };
        if let Some(e) = &s.error {
            return Some(format!("squeue: {e}"));
        }
        Some(
            s.tasks
                .iter()
                .find(|t| t.worker_id() == id)
                .map_or_else(|| "ended".into(), slurm::Task::describe),
        )
    }

    /// Asks every worker to stop (SIGTERM, or `scancel`): each gives its
    /// job back.
    fn stop(&mut self, what: &str) {
        match self {
            Workers::Local(children) => children.iter().for_each(|(_, c)| terminate(c)),
            Workers::Slurm(s) => s.cancel(what),
        }
    }

    /// How long stopped workers get before the manager is stopped anyway.
    fn stop_grace(&self) -> Duration {
        match self {
            Workers::Local(_) => Duration::from_secs(15),
            // scancel's SIGKILL comes after the cluster's KillWait (30 s by default).
            Workers::Slurm(_) => Duration::from_secs(40),
        }
    }

    /// Each worker's log: (label, path).
    fn logs(&self, logs: &Path) -> Vec<(String, PathBuf)> {
        self.labels()
            .into_iter()
            .map(|(label, id)| {
                let file = match self {
                    Workers::Local(_) => format!("worker-{id}.log"),
                    Workers::Slurm(_) => format!("slurm-{label}.log"),
                };
                (label, logs.join(file))
            })
            .collect()
    }

    /// After the manager: waits until `deadline` for the workers to leave,
    /// then stops the rest and waits for them.
    fn finish(&mut self, what: &str, deadline: Instant) {
        match self {
            Workers::Local(children) => {
                for (id, c) in children.iter_mut() {
                    while c.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                        std::thread::sleep(Duration::from_millis(100));
                    }
                    if c.try_wait().ok().flatten().is_none() {
                        eprintln!("{what}: stopping worker {id}");
                        terminate(c);
                        let _ = c.wait();
                    }
                }
            }
            Workers::Slurm(s) => {
                let gone = |s: &mut SlurmWorkers, until: Instant| loop {
                    s.query();
                    if s.error.is_none() && s.tasks.is_empty() {
                        return true;
                    }
                    if Instant::now() >= until {
                        return false;
                    }
                    std::thread::sleep(Duration::from_millis(500));
                };
                if gone(s, deadline) {
                    return;
                }
                if !s.cancelled {
                    eprintln!("{what}: cancelling Slurm job {}", s.submission.job_id);
                    s.cancel(what);
                }
                if !gone(s, Instant::now() + Duration::from_secs(60)) {
                    eprintln!(
                        "{what}: Slurm job {} still has {} live task(s){}; see `squeue -j {}`",
                        s.submission.job_id,
                        s.tasks.len(),
                        s.error
                            .as_ref()
                            .map(|e| format!(" ({e})"))
                            .unwrap_or_default(),
                        s.submission.job_id
                    );
                }
            }
        }
    }
}

/// The error a process's log ends with (its last `Error:` and the lines
/// after it, without a backtrace), else its last lines.
fn error_of(log: &str) -> String {
    let lines: Vec<&str> = log.lines().collect();
    match lines.iter().rposition(|l| l.starts_with("Error: ")) {
        Some(i) => lines[i..]
            .iter()
            .take_while(|l| !l.trim_start().starts_with("Stack backtrace:"))
            .copied()
            .collect::<Vec<_>>()
            .join("\n"),
        None => lines[lines.len().saturating_sub(8)..].join("\n"),
    }
}

struct Display {
    /// `evolve` or `sweep`, before each plain event line.
    what: &'static str,
    /// Events of the run's log already printed.
    shown: std::cell::Cell<usize>,
    multi: MultiProgress,
    main: ProgressBar,
    /// Each worker's id and its bar.
    workers: Vec<(String, ProgressBar)>,
    max_species: usize,
}

impl Display {
    fn new(cfg: &EvolveConfig, workers: Vec<(String, String)>, what: &'static str) -> Display {
        let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr_with_hz(4));
        let main = multi.add(ProgressBar::new(cfg.limits.max_species as u64));
        main.set_style(
            ProgressStyle::with_template("{elapsed_precise} species {pos}/{len} [{bar:30}] {msg}")
                .expect("static template")
                .progress_chars("=> "),
        );
        let width = workers.iter().map(|(l, _)| l.len()).max().unwrap_or(2);
        let workers = workers
            .into_iter()
            .map(|(label, id)| {
                let b = multi.add(ProgressBar::new(1));
                b.set_style(
                    ProgressStyle::with_template(&format!(
                        "  {{prefix:{width}}} [{{bar:24}}] {{msg}}"
                    ))
                    .expect("static template")
                    .progress_chars("=> "),
                );
                b.set_prefix(label);
                b.set_message("starting");
                (id, b)
            })
            .collect();
        Display {
            what,
            shown: std::cell::Cell::new(0),
            multi,
            main,
            workers,
            max_species: cfg.limits.max_species,
        }
    }

    fn update(&self, snap: &Snapshot, placed: &Workers) {
        // The run's event log streams above the bars (or to a log file,
        // where the bars hide themselves).
        let hidden = self.multi.is_hidden();
        for (_, text) in snap.events.iter().skip(self.shown.get()) {
            if hidden {
                eprintln!("{}: {text}", self.what);
            } else {
                let _ = self.multi.println(text);
            }
        }
        self.shown.set(snap.events.len());
        let generation = snap.species.iter().map(|s| s.generation).max().unwrap_or(0);
        let count = |s: JobState| snap.jobs.iter().filter(|j| j.state == s).count();
        self.main.set_length(self.max_species as u64);
        self.main.set_position(snap.species.len() as u64);
        self.main.set_message(format!(
            "generation {generation} · jobs {} done, {} running, {} queued, {} failed · ANNECS {}",
            count(JobState::Done),
            count(JobState::Leased),
            count(JobState::Queued),
            count(JobState::Failed),
            snap.terrains.iter().filter(|t| t.admitted).count()
        ));
        for (id, bar) in &self.workers {
            let placement = placed.placement(id);
            let job = snap.jobs.iter().find(|j| {
                j.state == JobState::Leased && j.lease.as_ref().is_some_and(|l| &l.worker == id)
            });
            match job {
                Some(j) => {
                    let p = j.lease.as_ref().and_then(|l| l.progress.clone());
                    let (it, total, phase, sps) = p
                        .map(|p| (p.iteration, p.iterations, p.phase.as_str(), p.steps_per_s))
                        .unwrap_or((0, 0, "starting", 0.0));
                    bar.set_length(total.max(1));
                    bar.set_position(it);
                    let on = placement.map(|p| format!(" · {p}")).unwrap_or_default();
                    bar.set_message(format!(
                        "job {} {} · {phase} {it}/{total} · {sps:.0} env steps/s{on}",
                        j.id,
                        j.spec.kind()
                    ));
                }
                None => {
                    bar.set_length(1);
                    bar.set_position(0);
                    let state = if snap.complete { "done" } else { "idle" };
                    bar.set_message(match placement {
                        Some(p) => format!("{state} · {p}"),
                        None => state.to_string(),
                    });
                }
            }
        }
    }

    fn finish(&self) {
        for (_, b) in &self.workers {
            b.finish();
        }
        self.main.finish();
        let _ = self.multi.clear();
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_managers_error_is_found_above_its_backtrace() {
        let log = "manager: run x\nError: run x in runs/x was started with another config\n\nCaused by:\n    y\n\nStack backtrace:\n   0: foo\n   1: bar\n";
        let e = super::error_of(log);
        assert!(
            e.starts_with("Error: run x") && e.contains("Caused by") && !e.contains("foo"),
            "{e}"
        );
        assert_eq!(super::error_of("a\nb"), "a\nb");
    }
}
