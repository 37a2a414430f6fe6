//! `pedigree evolve`: the main job on one machine — a manager and N local
//! workers as separate processes over zenoh on loopback, with a live
//! display read from the store (generation, each worker's job and env
//! steps/s).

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
use crate::snapshot::Snapshot;
use pedigree_evo::config::{ControlAuth, EvolveConfig};
use pedigree_evo::records::JobState;
use pedigree_proto::commands::{Command as _, ManagerArgs, WorkerArgs, DEFAULT_MANAGER_TIMEOUT_S};

use crate::store::{self, Store};

/// What `pedigree evolve` / `sweep` is told.
#[derive(Debug, Clone)]
pub struct EvolveOptions {
    /// The manager to start: its config and run folder (`--listen` is
    /// filled in from the config when not given).
    pub manager: ManagerArgs,
    /// Override of the config's `workers`.
    pub workers: Option<usize>,
    /// The `pedigree` binary.
    pub binary: PathBuf,
    /// `evolve` or `sweep`, for the display and the log lines.
    pub what: &'static str,
}

fn spawn(binary: &Path, args: &[OsString], log: &Path) -> Result<Child> {
    spawn_logged(Command::new(binary).args(args), log, libc::SIGTERM)
}

/// Runs the manager and the local workers of the run of `cfg`; returns the
/// manager's exit code.
pub fn run(cfg: &EvolveConfig, opts: &EvolveOptions, stop: Arc<AtomicBool>) -> Result<i32> {
    let what = opts.what;
    let workers = opts.workers.unwrap_or(cfg.workers).max(1);
    let listen = opts
        .manager
        .listen
        .clone()
        .unwrap_or_else(|| cfg.control.listen.clone());
    let dir = opts.manager.out.join(&cfg.name);
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| logs.display().to_string())?;
    cfg.control.check_listen(&listen).context("--listen")?;
    // Made before anyone starts, so the workers find them.
    let credentials = (cfg.control.zenoh_config.is_none() && cfg.control.auth == ControlAuth::Run)
        .then(|| credentials::ensure(&dir, &cfg.name).map(|_| credentials::worker_dir(&dir)))
        .transpose()?;
    let manager_args = ManagerArgs {
        listen: Some(listen.clone()),
        ..opts.manager.clone()
    };
    let mut manager = spawn(
        &opts.binary,
        &manager_args.argv(),
        &logs.join("manager.log"),
    )?;
    let mut children: Vec<(String, Child)> = Vec::new();
    for i in 0..workers {
        let id = format!("w{i}");
        let args = WorkerArgs {
            run: cfg.name.clone(),
            connect: listen.clone(),
            credentials: credentials.clone(),
            zenoh_config: cfg.control.zenoh_config.clone(),
            dir: Some(dir.join("workers").join(&id)),
            id: Some(id.clone()),
            max_jobs: None,
            manager_timeout_s: DEFAULT_MANAGER_TIMEOUT_S,
            progress_s: cfg.jobs.progress_s,
        };
        let child = spawn(
            &opts.binary,
            &args.argv(),
            &logs.join(format!("worker-{id}.log")),
        )?;
        children.push((id, child));
    }
    eprintln!(
        "{what}: run {} in {} — manager + {workers} worker(s) on {listen}; logs in {}",
        cfg.name,
        dir.display(),
        logs.display()
    );
    let display = Display::new(cfg, workers, what);
    let db = store::store_path(&dir);
    let mut stopping_since: Option<Instant> = None;
    let mut workers_gone_since: Option<Instant> = None;
    let mut complete = false;
    let mut workers_failed = false;
    let code = loop {
        if let Some(status) = manager.try_wait()? {
            break status.code().unwrap_or(1);
        }
        let workers_gone = children
            .iter_mut()
            .all(|(_, c)| c.try_wait().ok().flatten().is_some());
        if stop.load(Ordering::Relaxed) && stopping_since.is_none() {
            stopping_since = Some(Instant::now());
            eprintln!("{what}: stopping; the run resumes with the same command");
            // Workers first, so they can give their jobs back to the manager.
            for (_, c) in &children {
                terminate(c);
            }
        }
        if let Some(since) = stopping_since {
            if workers_gone || since.elapsed() > Duration::from_secs(15) {
                terminate(&manager);
            }
        }
        if let Ok(store) = Store::open_read_only(&db) {
            if let Ok(snap) = Snapshot::read(&store) {
                complete = snap.complete;
                display.update(&snap);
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
                for (id, _) in &children {
                    let log = logs.join(format!("worker-{id}.log"));
                    let text = std::fs::read_to_string(&log).unwrap_or_default();
                    eprintln!("  worker {id}: {}", error_of(&text).trim_end());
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
            display.update(&snap);
        }
    }
    display.finish();
    // Workers leave on `Done`; give them a moment, then stop the rest.
    let deadline = Instant::now() + Duration::from_secs(20);
    for (id, c) in &mut children {
        while c.try_wait()?.is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(100));
        }
        if c.try_wait()?.is_none() {
            eprintln!("{what}: stopping worker {id}");
            terminate(c);
            let _ = c.wait();
        }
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
    workers: Vec<ProgressBar>,
    max_species: usize,
}

impl Display {
    fn new(cfg: &EvolveConfig, workers: usize, what: &'static str) -> Display {
        let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr_with_hz(4));
        let main = multi.add(ProgressBar::new(cfg.limits.max_species as u64));
        main.set_style(
            ProgressStyle::with_template("{elapsed_precise} species {pos}/{len} [{bar:30}] {msg}")
                .expect("static template")
                .progress_chars("=> "),
        );
        let workers = (0..workers)
            .map(|i| {
                let b = multi.add(ProgressBar::new(1));
                b.set_style(
                    ProgressStyle::with_template("  {prefix:4} [{bar:24}] {msg}")
                        .expect("static template")
                        .progress_chars("=> "),
                );
                b.set_prefix(format!("w{i}"));
                b.set_message("starting");
                b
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

    fn update(&self, snap: &Snapshot) {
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
        for (i, bar) in self.workers.iter().enumerate() {
            let id = format!("w{i}");
            let job = snap.jobs.iter().find(|j| {
                j.state == JobState::Leased && j.lease.as_ref().is_some_and(|l| l.worker == id)
            });
            match job {
                Some(j) => {
                    let p = j.lease.as_ref().and_then(|l| l.progress.clone());
                    let (it, total, phase, sps) = p
                        .map(|p| (p.iteration, p.iterations, p.phase, p.steps_per_s))
                        .unwrap_or((0, 0, "starting".into(), 0.0));
                    bar.set_length(total.max(1));
                    bar.set_position(it);
                    bar.set_message(format!(
                        "job {} {} · {phase} {it}/{total} · {sps:.0} env steps/s",
                        j.id,
                        j.spec.kind()
                    ));
                }
                None => {
                    bar.set_length(1);
                    bar.set_position(0);
                    bar.set_message(if snap.complete { "done" } else { "idle" });
                }
            }
        }
    }

    fn finish(&self) {
        for b in &self.workers {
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
