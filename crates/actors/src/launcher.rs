//! `pedigree launch`: spawns a job's process graph (the learner, one expert
//! per parent, the sim actors), supervises it (a crashed sim or expert is
//! restarted with backoff, up to a limit), forwards SIGINT/SIGTERM to the
//! learner for a clean stop with a final checkpoint, leaves no orphans
//! (children die with the launcher: `PR_SET_PDEATHSIG`) and no stale shared
//! memory, and exits with the learner's status.

use std::fs::File;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_learn::RunFolder;
use pedigree_proto::ipc::{check_job_name, Role};
use pedigree_proto::TrainConfig;

use crate::ipc;
use crate::metrics::Reporter;

/// What `pedigree launch` is told.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// The job file.
    pub config: PathBuf,
    /// Job name (default: the file's `name`).
    pub job: Option<String>,
    /// Where run folders go (`<out>/<name>/jobs/<job>/`).
    pub out: PathBuf,
    /// `--resume` for the learner.
    pub resume: Option<String>,
    /// Student device.
    pub device: String,
    /// Override of `budget.iterations` for the learner.
    pub iterations: Option<u64>,
    /// Override of `budget.max_minutes` for the learner.
    pub max_minutes: Option<f64>,
    /// The `pedigree` binary to spawn.
    pub binary: PathBuf,
}

struct Proc {
    role: Role,
    index: u32,
    args: Vec<String>,
    log: Option<PathBuf>,
    child: Option<Child>,
    restarts: u32,
    restart_at: Option<Instant>,
    given_up: bool,
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => format!("signal {s}"),
        _ => "unknown status".into(),
    }
}

fn spawn(binary: &Path, p: &mut Proc, learner: bool) -> Result<()> {
    let mut cmd = Command::new(binary);
    cmd.args(&p.args).stdin(Stdio::null());
    match &p.log {
        Some(path) => {
            let f = File::options()
                .create(true)
                .append(true)
                .open(path)
                .with_context(|| path.display().to_string())?;
            cmd.stdout(f.try_clone()?).stderr(f);
        }
        None => {
            cmd.stdout(Stdio::inherit()).stderr(Stdio::inherit());
        }
    }
    // The learner gets SIGTERM when the launcher dies (so it checkpoints);
    // the others SIGKILL. Its own process group keeps a terminal's Ctrl-C
    // to the launcher, which forwards it in order.
    let death_signal = if learner {
        libc::SIGTERM
    } else {
        libc::SIGKILL
    };
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            libc::setpgid(0, 0);
            if libc::prctl(libc::PR_SET_PDEATHSIG, death_signal) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let child = cmd
        .spawn()
        .with_context(|| format!("spawning {} {}", binary.display(), p.args.join(" ")))?;
    p.child = Some(child);
    Ok(())
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(child.id() as libc::pid_t, sig) };
}

/// Runs the graph of `opts.config`; returns the learner's exit code.
pub fn run(opts: &LaunchOptions, stop: Arc<AtomicBool>) -> Result<i32> {
    let cfg = TrainConfig::from_file(&opts.config)?;
    let job = opts.job.clone().unwrap_or_else(|| cfg.name.clone());
    check_job_name(&job).map_err(|e| anyhow!(e))?;
    let folder = RunFolder::of_graph_job(&opts.out, &cfg.name, &job);
    let job_dir = folder.path();
    let logs = folder.logs();
    let metrics_dir = folder.process_metrics();
    for d in [&logs, &metrics_dir] {
        std::fs::create_dir_all(d).with_context(|| d.display().to_string())?;
    }
    let cleaned = ipc::clean_dead_nodes();
    if cleaned > 0 {
        eprintln!("launcher: removed the resources of {cleaned} dead iceoryx2 node(s)");
    }
    let existing = ipc::job_services(&job);
    if existing
        .iter()
        .any(|s| s.starts_with(&format!("pedigree/{job}/obs ")))
    {
        bail!(
            "job {job} is already running on this host (its services: {}); stop it first or pass --job with another name",
            existing.join(", ")
        );
    }
    let config = std::fs::canonicalize(&opts.config)
        .with_context(|| opts.config.display().to_string())?
        .display()
        .to_string();
    let s = |x: &str| x.to_string();
    let sims = cfg.sim_actors();
    let mut learner_args = vec![
        s("learn"),
        config.clone(),
        s("--job"),
        job.clone(),
        s("--dir"),
        job_dir.display().to_string(),
        s("--expect-sims"),
        // Each lane joins as an actor of its own.
        sims.iter().map(|p| p.lanes).sum::<usize>().to_string(),
        s("--device"),
        opts.device.clone(),
    ];
    if let Some(r) = &opts.resume {
        learner_args.push(format!("--resume={r}"));
    }
    if let Some(i) = opts.iterations {
        learner_args.push(format!("--iterations={i}"));
    }
    if let Some(m) = opts.max_minutes {
        learner_args.push(format!("--max-minutes={m}"));
    }
    let mut procs = vec![Proc {
        role: Role::Learner,
        index: 0,
        args: learner_args,
        log: None,
        child: None,
        restarts: 0,
        restart_at: None,
        given_up: false,
    }];
    for (i, e) in cfg.experts.iter().enumerate() {
        let terrains: Vec<String> = e.terrains.iter().map(|t| t.to_string()).collect();
        procs.push(Proc {
            role: Role::Expert,
            index: i as u32,
            args: vec![
                s("expert"),
                s("--job"),
                job.clone(),
                s("--index"),
                i.to_string(),
                s("--checkpoint"),
                e.checkpoint.display().to_string(),
                s("--terrains"),
                terrains.join(","),
                s("--metrics-dir"),
                metrics_dir.display().to_string(),
            ],
            log: Some(logs.join(format!("expert-{i}.log"))),
            child: None,
            restarts: 0,
            restart_at: None,
            given_up: false,
        });
    }
    for plan in &sims {
        let terrains: Vec<String> = plan.terrains.iter().map(|t| t.to_string()).collect();
        procs.push(Proc {
            role: Role::Sim,
            index: plan.id,
            args: vec![
                s("sim"),
                s("--job"),
                job.clone(),
                s("--id"),
                plan.id.to_string(),
                s("--envs"),
                plan.envs.to_string(),
                s("--lanes"),
                plan.lanes.to_string(),
                s("--terrain-index"),
                terrains.join(","),
                s("--config"),
                config.clone(),
                s("--metrics-dir"),
                metrics_dir.display().to_string(),
            ],
            log: Some(logs.join(format!("sim-{}.log", plan.id))),
            child: None,
            restarts: 0,
            restart_at: None,
            given_up: false,
        });
    }
    eprintln!(
        "launcher: job {job}: learner, {} expert(s), {} sim actor(s) → {} (logs in {})",
        cfg.experts.len(),
        sims.len(),
        job_dir.display(),
        logs.display()
    );
    for (k, p) in procs.iter_mut().enumerate() {
        spawn(&opts.binary, p, k == 0)?;
    }
    let node = ipc::node(&format!("pedigree-launcher-{job}"))?;
    let mut metrics = Reporter::new(&node, &job, Role::Launcher, 0, Some(&metrics_dir))?;
    let mut total_restarts = 0u32;
    let mut forwarded = false;
    let learner_status = loop {
        if stop.load(Ordering::Relaxed) && !forwarded {
            eprintln!("launcher: stopping job {job}: the learner writes a final checkpoint");
            if let Some(c) = &procs[0].child {
                signal(c, libc::SIGTERM);
            }
            forwarded = true;
        }
        if let Some(c) = procs[0].child.as_mut() {
            if let Some(status) = c.try_wait()? {
                break status;
            }
        }
        for p in procs.iter_mut().skip(1) {
            if p.given_up {
                continue;
            }
            if let Some(at) = p.restart_at {
                if Instant::now() >= at && !forwarded {
                    p.restart_at = None;
                    eprintln!("launcher: restarting {} {}", p.role.name(), p.index);
                    spawn(&opts.binary, p, false)?;
                }
                continue;
            }
            let Some(c) = p.child.as_mut() else { continue };
            let Some(status) = c.try_wait()? else {
                continue;
            };
            p.child = None;
            if forwarded {
                continue;
            }
            if status.success() {
                eprintln!(
                    "launcher: {} {} exited cleanly ({}): left the job, not restarted",
                    p.role.name(),
                    p.index,
                    describe(status)
                );
                p.given_up = true;
                continue;
            }
            if p.restarts >= cfg.graph.restart_limit {
                eprintln!(
                    "launcher: {} {} died ({}) and has used its {} restarts; giving up on it",
                    p.role.name(),
                    p.index,
                    describe(status),
                    cfg.graph.restart_limit
                );
                p.given_up = true;
                continue;
            }
            let delay = cfg.graph.restart_backoff_s * 2f64.powi(p.restarts as i32);
            p.restarts += 1;
            total_restarts += 1;
            eprintln!(
                "launcher: {} {} died ({}); restart {}/{} in {delay:.1} s (log: {})",
                p.role.name(),
                p.index,
                describe(status),
                p.restarts,
                cfg.graph.restart_limit,
                p.log
                    .as_ref()
                    .map_or(String::new(), |l| l.display().to_string())
            );
            p.restart_at = Some(Instant::now() + Duration::from_secs_f64(delay));
        }
        let alive = procs.iter().filter(|p| p.child.is_some()).count();
        metrics.counters[..2].copy_from_slice(&[alive as f64, total_restarts as f64]);
        metrics.tick();
        metrics.wait_begin();
        std::thread::sleep(Duration::from_millis(50));
        metrics.wait_end();
    };
    // The learner is done: the rest leave on its stop message; whoever
    // does not within a few seconds is terminated, then killed.
    let term_at = Instant::now() + Duration::from_secs(5);
    let kill_at = term_at + Duration::from_secs(3);
    let mut termed = false;
    loop {
        let now = Instant::now();
        let mut running = 0;
        for p in procs.iter_mut().skip(1) {
            if let Some(c) = p.child.as_mut() {
                if c.try_wait()?.is_some() {
                    p.child = None;
                } else {
                    running += 1;
                    if now >= kill_at {
                        signal(c, libc::SIGKILL);
                    } else if now >= term_at && !termed {
                        signal(c, libc::SIGTERM);
                    }
                }
            }
        }
        if running == 0 {
            break;
        }
        termed |= now >= term_at;
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(metrics);
    drop(node);
    ipc::clean_dead_nodes();
    let left = ipc::job_services(&job);
    if !left.is_empty() {
        eprintln!(
            "launcher: warning: iceoryx2 services of job {job} remain: {}",
            left.join(", ")
        );
    }
    eprintln!(
        "launcher: job {job}: learner ended with {}",
        describe(learner_status)
    );
    Ok(learner_status
        .code()
        .unwrap_or_else(|| 128 + learner_status.signal().unwrap_or(0)))
}
