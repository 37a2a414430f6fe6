//! `pedigree evolve | sweep | manager | worker | status | tree`: the evolution's
//! command line; the work lives in `pedigree-evo`.

use std::path::PathBuf;

use anyhow::{anyhow, bail, Result};
use pedigree_evo::snapshot::{self, Snapshot};
use pedigree_evo::{evolve, manager, store, worker};
use pedigree_learn::session::stop_flag;
use pedigree_report::evolution as report;

/// Arguments of `pedigree evolve`.
#[derive(clap::Args)]
pub struct EvolveArgs {
    /// Evolution config (e.g. configs/quickstart.toml).
    config: PathBuf,
    /// Where run folders go.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Local workers (default: the config's `workers`).
    #[arg(long)]
    workers: Option<usize>,
    /// The manager's zenoh endpoint (default: the config's `control.listen`).
    #[arg(long)]
    listen: Option<String>,
}

/// Arguments of `pedigree sweep`.
#[derive(clap::Args)]
pub struct SweepArgs {
    /// Sweep config (e.g. configs/sweeps/quick.toml).
    config: PathBuf,
    /// Where run folders go.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Local workers (default: the config's `workers`).
    #[arg(long)]
    workers: Option<usize>,
    /// The manager's zenoh endpoint (default: the config's `control.listen`).
    #[arg(long)]
    listen: Option<String>,
    /// Only (re)write the report from the run's store (recording the best
    /// species' episodes it lacks); train nothing.
    #[arg(long)]
    report: bool,
}

/// Arguments of `pedigree manager`.
#[derive(clap::Args)]
pub struct ManagerArgs {
    /// Evolution config; restarting with the same config resumes the run.
    config: PathBuf,
    /// Where run folders go.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 for workers on
    /// other hosts (default: the config's `control.listen`, loopback).
    #[arg(long)]
    listen: Option<String>,
    /// CONFIG is a sweep (as `pedigree sweep` starts it).
    #[arg(long)]
    sweep: bool,
}

/// Arguments of `pedigree worker`.
#[derive(clap::Args)]
pub struct WorkerArgs {
    /// The run's name (the config's `name`).
    #[arg(long)]
    run: String,
    /// The manager's zenoh endpoint.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    connect: String,
    /// A zenoh config file (JSON5) for TLS and access control.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// This worker's folder (blob cache, job folders); default
    /// runs/<run>/workers/<id>.
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Worker id (default: <host>-<pid>).
    #[arg(long)]
    id: Option<String>,
    /// Exit after this many jobs.
    #[arg(long)]
    max_jobs: Option<usize>,
    /// Give up when no manager answers for this long, seconds.
    #[arg(long, default_value_t = 600.0)]
    manager_timeout_s: f64,
    /// Seconds between progress messages (keep well under the lease).
    #[arg(long, default_value_t = 2.0)]
    progress_s: f64,
}

/// Arguments of `pedigree status`.
#[derive(clap::Args)]
pub struct StatusArgs {
    /// Run folder (runs/<name>).
    run: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// Output formats of `pedigree tree`.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum TreeFormat {
    /// Graphviz DOT.
    Dot,
    /// JSON.
    Json,
    /// Standalone SVG.
    Svg,
}

/// Arguments of `pedigree tree`.
#[derive(clap::Args)]
pub struct TreeArgs {
    /// Run folder (runs/<name>).
    run: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value = "dot")]
    format: TreeFormat,
    /// Also (re)write the run's report/ folder, recording the episodes of
    /// the best species it lacks.
    #[arg(long)]
    report: bool,
}

/// `pedigree evolve`.
pub fn evolve(args: &EvolveArgs) -> Result<i32> {
    let stop = stop_flag()?;
    evolve::run(
        &evolve::EvolveOptions {
            config: args.config.clone(),
            out: args.out.clone(),
            workers: args.workers,
            listen: args.listen.clone(),
            binary: std::env::current_exe()?,
            sweep: false,
        },
        stop,
    )
}

/// `pedigree sweep`.
pub fn sweep(args: &SweepArgs) -> Result<i32> {
    if args.report {
        let cfg = pedigree_evo::sweep::SweepConfig::from_file(&args.config)?;
        let dir = args.out.join(&cfg.name);
        let store = store::open_run(&dir)?;
        record_missing(&dir, &store, &cfg.job.env, "warning")?;
        let report = pedigree_report::sweep::write(&dir, &store, &cfg)?;
        eprintln!("sweep: report written to {}", report.display());
        return Ok(0);
    }
    let stop = stop_flag()?;
    evolve::run(
        &evolve::EvolveOptions {
            config: args.config.clone(),
            out: args.out.clone(),
            workers: args.workers,
            listen: args.listen.clone(),
            binary: std::env::current_exe()?,
            sweep: true,
        },
        stop,
    )
}

/// `pedigree manager`: runs the manager, then writes the report of a
/// completed run (the sweep's or the evolution's).
pub fn manager(args: &ManagerArgs) -> Result<()> {
    let stop = stop_flag()?;
    let Some(dir) = manager::run(
        &manager::ManagerOptions {
            config: args.config.clone(),
            out: args.out.clone(),
            listen: args.listen.clone(),
            sweep: args.sweep,
        },
        stop,
    )?
    else {
        return Ok(());
    };
    let store = store::open_run(&dir)?;
    let report = if args.sweep {
        let cfg = pedigree_evo::sweep::SweepConfig::from_file(&args.config)?;
        record_missing(&dir, &store, &cfg.job.env, "manager")?;
        pedigree_report::sweep::write(&dir, &store, &cfg)?
    } else {
        let cfg = pedigree_evo::EvolveConfig::from_file(&args.config)?;
        record_missing(&dir, &store, &cfg.job.env, "manager")?;
        report::write(&dir, &store)?
    };
    eprintln!("manager: run complete; report in {}", report.display());
    Ok(())
}

/// `pedigree worker`.
pub fn worker(args: &WorkerArgs) -> Result<()> {
    if !args.progress_s.is_finite() || args.progress_s <= 0.0 {
        bail!("--progress-s must be positive");
    }
    let stop = stop_flag()?;
    let id = args.id.clone();
    let dir = args.dir.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(&args.run).join("workers").join(
            id.clone()
                .unwrap_or_else(|| format!("pid{}", std::process::id())),
        )
    });
    worker::run(
        worker::WorkerOptions {
            run: args.run.clone(),
            connect: args.connect.clone(),
            zenoh_config: args.zenoh_config.clone(),
            dir,
            id,
            max_jobs: args.max_jobs,
            manager_timeout_s: args.manager_timeout_s,
            progress_s: args.progress_s,
            binary: std::env::current_exe()?,
        },
        stop,
    )
}

/// `pedigree status`.
pub fn status(args: &StatusArgs) -> Result<()> {
    let store = store::open_run(&args.run)?;
    let snap = Snapshot::read(&store)?;
    if args.json {
        let mut v = report::json(&snap);
        let jobs: Vec<_> = snap
            .jobs
            .iter()
            .map(|j| {
                serde_json::json!({
                    "id": j.id,
                    "kind": j.spec.kind(),
                    "state": format!("{:?}", j.state).to_lowercase(),
                    "attempt": j.attempt,
                    "failures": j.failures,
                    "worker": j.lease.as_ref().map(|l| l.worker.clone()).or(j.done_worker.clone()),
                })
            })
            .collect();
        v["jobs"] = serde_json::Value::Array(jobs);
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", snapshot::status_text(&snap));
    }
    Ok(())
}

/// Records the best species' episodes the report does not have yet; a
/// missing one is a warning (prefixed `who: `), never an error.
fn record_missing(
    run: &std::path::Path,
    store: &store::Store,
    env: &pedigree_proto::EnvConfig,
    who: &str,
) -> Result<()> {
    let binary = std::env::current_exe()?;
    for problem in report::record_best(run, store, env, &binary, 10.0)? {
        eprintln!("{who}: {problem}");
    }
    Ok(())
}

/// `pedigree tree`.
pub fn tree(args: &TreeArgs) -> Result<()> {
    let store = store::open_run(&args.run)?;
    let snap = Snapshot::read(&store)?;
    match args.format {
        TreeFormat::Dot => print!("{}", report::dot(&snap)),
        TreeFormat::Svg => print!("{}", report::svg(&snap)),
        TreeFormat::Json => println!("{}", serde_json::to_string_pretty(&report::json(&snap))?),
    }
    if args.report {
        let text = store
            .meta("config")?
            .ok_or_else(|| anyhow!("{}: the store holds no config", args.run.display()))?;
        let cfg: pedigree_evo::EvolveConfig = toml::from_str(&text)
            .map_err(|e| anyhow!("{}: the stored config: {e}", args.run.display()))?;
        record_missing(&args.run, &store, &cfg.job.env, "warning")?;
        let dir = report::write(&args.run, &store)?;
        eprintln!("report written to {}", dir.display());
    }
    Ok(())
}
