//! `pedigree launch`: spawns a job's process graph (the learner, one expert
//! per parent, the sim actors), supervises it (a crashed sim or expert is
//! restarted with backoff, up to a limit), forwards SIGINT/SIGTERM to the
//! learner for a clean stop with a final checkpoint, leaves no orphans
//! (children die with the launcher: `PR_SET_PDEATHSIG`) and no stale shared
//! memory, and exits with the learner's status.

use std::ffi::OsString;
use std::fs::File;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_learn::RunFolder;
use pedigree_proto::commands::{
    Command as _, ExpertArgs, LaunchArgs, LearnArgs, SimArgs, DEFAULT_CONNECT_TIMEOUT_S,
};
use pedigree_proto::ipc::{LauncherCounters, Role};
use pedigree_proto::{Name, TrainConfig};

use pedigree_monitor::{prune_dead_targets, Endpoint, Identity};

use crate::ipc;
use crate::metrics::Reporter;

/// What `pedigree launch` is told.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// Its command line.
    pub args: LaunchArgs,
    /// The `pedigree` binary to spawn.
    pub binary: PathBuf,
}

struct Proc {
    role: Role,
    index: u32,
    args: Vec<OsString>,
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
        .with_context(|| format!("spawning {} {:?}", binary.display(), p.args))?;
    p.child = Some(child);
    Ok(())
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(child.id() as libc::pid_t, sig) };
}

/// Runs the graph of `opts.config`; returns the learner's exit code.
pub fn run(opts: &LaunchOptions, stop: Arc<AtomicBool>) -> Result<i32> {
    let args = &opts.args;
    let cfg = TrainConfig::from_file(&args.config)?;
    if let Some(why) = cfg.graph_envs_mismatch() {
        eprintln!("launcher: warning: {}: {why}", args.config.display());
    }
    let job = match &args.job {
        Some(job) => job.clone(),
        // TrainConfig::validate checked it by the same rule.
        None => Name::new(cfg.name.as_str())
            .map_err(|e| anyhow!("{}: name: {e}", args.config.display()))?,
    };
    let folder = RunFolder::of_graph_job(&args.out, &cfg.name, &job);
    let job_dir = folder.path();
    let logs = folder.logs();
    let metrics_dir = folder.process_metrics();
    for d in [&logs, &metrics_dir] {
        std::fs::create_dir_all(d).with_context(|| d.display().to_string())?;
    }
    // What an earlier graph of this job left (a killed launcher, a process
    // killed mid-creation) would read as "already running" below.
    match ipc::reap_job_services(&job, HALF_MADE_AGE) {
        Ok(reaped) if reaped.removed_any() => {
            eprintln!("launcher: {}", describe_reaped(&job, &reaped))
        }
        Ok(_) => {}
        Err(e) => eprintln!("launcher: warning: cleaning up job {job}'s iceoryx2 services: {e:#}"),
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
    let config =
        std::fs::canonicalize(&args.config).with_context(|| args.config.display().to_string())?;
    // The command line's endpoint, else the job's: the launcher's own, and
    // the range its children take theirs from.
    let metrics_args = args.metrics.or_addr(cfg.graph.metrics_addr);
    if metrics_args.metrics_addr.is_none() && metrics_args.metrics_targets.is_some() {
        bail!(
            "--metrics-targets needs an address to serve: --metrics-addr, or [graph] metrics_addr in {}",
            args.config.display()
        );
    }
    let endpoint = Endpoint::serve(
        &metrics_args,
        &Identity {
            role: "launcher",
            id: "0".into(),
            scope: ("pedigree_job", job.to_string()),
        },
    )?;
    if let Some(e) = &endpoint {
        eprintln!("launcher: metrics at http://{}/metrics", e.addr());
    }
    let sims = cfg.sim_actors();
    let learner = LearnArgs {
        config: config.clone(),
        job: job.clone(),
        dir: job_dir.to_path_buf(),
        // Each lane joins as an actor of its own.
        expect_sims: sims.iter().map(|p| p.lanes).sum(),
        run: args.run.clone(),
        metrics: metrics_args.clone(),
    };
    let proc = |role, index, args, log| Proc {
        role,
        index,
        args,
        log,
        child: None,
        restarts: 0,
        restart_at: None,
        given_up: false,
    };
    let mut procs = vec![proc(Role::Learner, 0, learner.argv(), None)];
    let indices = |t: &[usize]| {
        t.iter()
            .map(|t| t.to_string())
            .collect::<Vec<_>>()
            .join(",")
    };
    for (i, e) in cfg.experts.iter().enumerate() {
        let checkpoint = e.manifest(i, &args.config)?;
        let expert = ExpertArgs {
            job: job.clone(),
            index: i as u32,
            checkpoint: checkpoint.to_path_buf(),
            terrains: indices(&e.terrains),
            metrics_dir: Some(metrics_dir.clone()),
            connect_timeout: DEFAULT_CONNECT_TIMEOUT_S,
            metrics: metrics_args.clone(),
        };
        let log = logs.join(format!("expert-{i}.log"));
        procs.push(proc(Role::Expert, i as u32, expert.argv(), Some(log)));
    }
    for plan in &sims {
        let sim = SimArgs {
            job: job.clone(),
            id: Some(plan.id),
            envs: plan.envs,
            lanes: plan.lanes,
            terrain: Vec::new(),
            terrain_index: indices(&plan.terrains),
            config: Some(config.clone()),
            env: None,
            metrics_dir: Some(metrics_dir.clone()),
            connect_timeout: DEFAULT_CONNECT_TIMEOUT_S,
            metrics: metrics_args.clone(),
        };
        let log = logs.join(format!("sim-{}.log", plan.id));
        procs.push(proc(Role::Sim, plan.id, sim.argv(), Some(log)));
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
    // A child that was killed could not remove its metrics target file.
    let forget = || {
        if let Some(dir) = &metrics_args.metrics_targets {
            prune_dead_targets(dir);
        }
    };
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
                forget();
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
            forget();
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
        metrics.counters = LauncherCounters {
            children: alive as f64,
            restarts: total_restarts as f64,
        }
        .values();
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
                    forget();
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
    drop(endpoint);
    drop(node);
    // Every process of the graph has ended: whatever of the job is left
    // with no live owner is garbage now.
    match ipc::reap_job_services(&job, Duration::ZERO) {
        Ok(reaped) => {
            if reaped.removed_any() {
                eprintln!("launcher: {}", describe_reaped(&job, &reaped));
            }
            if !reaped.in_use.is_empty() {
                eprintln!(
                    "launcher: warning: iceoryx2 services of job {job} are still in use by live processes (an attached sim?): {}",
                    reaped.in_use.join(", ")
                );
            }
        }
        Err(e) => eprintln!("launcher: warning: cleaning up job {job}'s iceoryx2 services: {e:#}"),
    }
    eprintln!(
        "launcher: job {job}: learner ended with {}",
        describe(learner_status)
    );
    Ok(learner_status
        .code()
        .unwrap_or_else(|| 128 + learner_status.signal().unwrap_or(0)))
}

/// How old a half-made service file must be before a starting launcher
/// deletes it: well past iceoryx2's creation timeout (1 s), so a creator
/// still at work is never mistaken for a dead one.
const HALF_MADE_AGE: Duration = Duration::from_secs(10);

/// One line on what [`ipc::reap_job_services`] removed.
fn describe_reaped(job: &str, r: &ipc::Reaped) -> String {
    let mut parts = Vec::new();
    if r.dead_nodes > 0 {
        parts.push(format!(
            "the resources of {} dead iceoryx2 node(s)",
            r.dead_nodes
        ));
    }
    if !r.orphans.is_empty() {
        parts.push(format!("orphaned services {}", r.orphans.join(", ")));
    }
    if !r.half_made.is_empty() {
        parts.push(format!("half-made services {}", r.half_made.join(", ")));
    }
    format!("job {job}: removed {}", parts.join("; "))
}
