//! `pedigree evolve | sweep | manager | worker | status | tree`: the evolution's
//! command line; the work lives in `pedigree-runtime` (processes) and
//! `pedigree-evo` (the evolution itself). Whether a config is an evolution
//! or a sweep is decided here, once: [`run_definition`].

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_evo::config::{ClusterConfig, ClusterEngine};
use pedigree_evo::estimate::{self, Costs};
use pedigree_evo::sweep::SweepConfig;
use pedigree_evo::{EvolveConfig, RunDefinition};
use pedigree_learn::session::stop_flag;
use pedigree_proto::commands::{ManagerArgs, MetricsArgs, WorkerArgs};
use pedigree_report::evolution as report;
use pedigree_runtime::snapshot::{self, Snapshot};
use pedigree_runtime::{evolve, manager, slurm, store, worker};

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
    /// Where the workers run.
    #[command(flatten)]
    cluster: ClusterArgs,
    /// Print the most the run can cost (jobs, env steps, estimated time
    /// from the costs a finished run in `--out` measured) and train nothing.
    #[arg(long)]
    dry_run: bool,
    /// Prometheus metrics of the manager, the workers and their jobs.
    #[command(flatten)]
    metrics: MetricsArgs,
}

/// Where the workers run: overrides of the config's `[cluster]`
/// (docs/cluster.md).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ClusterArgs {
    /// Submit the workers to Slurm (an `sbatch` array job, one `pedigree
    /// worker` per task) instead of starting them here.
    #[arg(long)]
    slurm: bool,
    /// Slurm partition for the workers.
    #[arg(long, value_name = "P")]
    partition: Option<String>,
    /// CPUs per worker (`--cpus-per-task`; default: the config's, else 2).
    #[arg(long, value_name = "C")]
    worker_cpus: Option<u32>,
    /// GPUs per worker (`--gres=gpu:G`).
    #[arg(long, value_name = "G")]
    worker_gpus: Option<u32>,
    /// Time limit per worker (Slurm's `--time`, e.g. 04:00:00).
    #[arg(long, value_name = "T")]
    time: Option<String>,
    /// The endpoint the workers dial (default: `--listen`, with 0.0.0.0
    /// replaced by this host's name).
    #[arg(long)]
    connect: Option<String>,
}

impl ClusterArgs {
    /// The config's `[cluster]` with these overrides.
    fn over(&self, cfg: &ClusterConfig) -> Result<ClusterConfig> {
        let mut c = cfg.clone();
        if self.slurm {
            c.engine = ClusterEngine::Slurm;
        }
        let slurm_only = self.partition.is_some()
            || self.worker_cpus.is_some()
            || self.worker_gpus.is_some()
            || self.time.is_some()
            || self.connect.is_some();
        if slurm_only && c.engine != ClusterEngine::Slurm {
            bail!("--partition, --worker-cpus, --worker-gpus, --time and --connect place workers on a cluster: add --slurm (or set cluster.engine = \"slurm\")");
        }
        c.partition = self.partition.clone().or(c.partition);
        c.worker_cpus = self.worker_cpus.unwrap_or(c.worker_cpus);
        c.worker_gpus = self.worker_gpus.unwrap_or(c.worker_gpus);
        c.time = self.time.clone().or(c.time);
        c.connect = self.connect.clone().or(c.connect);
        c.validate()
            .map_err(|e| anyhow!("{e} (from the command line or [cluster])"))?;
        Ok(c)
    }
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
    /// Where the workers run.
    #[command(flatten)]
    cluster: ClusterArgs,
    /// Only (re)write the report from the run's store (recording the best
    /// species' episodes it lacks); train nothing.
    #[arg(long)]
    report: bool,
    /// Print the grid (every job, its env steps and scoring episodes) and
    /// its estimated time from the costs a finished run in `--out`
    /// measured; train nothing.
    #[arg(long, conflicts_with = "report")]
    dry_run: bool,
    /// Prometheus metrics of the manager, the workers and their jobs.
    #[command(flatten)]
    metrics: MetricsArgs,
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

/// Arguments of `pedigree verify`.
#[derive(clap::Args)]
pub struct VerifyArgs {
    /// Run folder (runs/<name>).
    run: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// `pedigree verify`: exits 1 when the run folder is damaged.
pub fn verify(args: &VerifyArgs) -> Result<()> {
    let v = pedigree_runtime::verify::verify(&args.run)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", v.text());
    }
    if !v.ok() {
        std::process::exit(1);
    }
    Ok(())
}

/// Arguments of `pedigree compare`.
#[derive(clap::Args)]
pub struct CompareArgs {
    /// Run folder A (runs/<name>).
    a: PathBuf,
    /// Run folder B.
    b: PathBuf,
    /// Also write the comparison (markdown) to this file.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// `pedigree compare`.
pub fn compare(args: &CompareArgs) -> Result<()> {
    let text = pedigree_report::compare::compare(&args.a, &args.b)?;
    print!("{text}");
    if let Some(out) = &args.out {
        std::fs::write(out, &text).with_context(|| out.display().to_string())?;
    }
    Ok(())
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

/// The run `config` defines: a sweep's (`sweep`, with the sweep config its
/// report reads) or an evolution's.
fn run_definition(config: &Path, sweep: bool) -> Result<(RunDefinition, Option<SweepConfig>)> {
    if sweep {
        let cfg = SweepConfig::from_file(config)?;
        Ok((cfg.definition()?, Some(cfg)))
    } else {
        Ok((
            RunDefinition::evolution(EvolveConfig::from_file(config)?),
            None,
        ))
    }
}

/// Starts the manager of the run `config` defines (a sweep's when
/// `sweep`) and its workers (local, or submitted to Slurm), with a display.
fn run_here(
    config: &Path,
    out: &Path,
    listen: Option<String>,
    workers: Option<usize>,
    cluster: &ClusterArgs,
    sweep: bool,
    metrics: &MetricsArgs,
) -> Result<i32> {
    // Absolute: a Slurm task starts in the run folder, not here.
    let metrics = MetricsArgs {
        metrics_targets: metrics
            .metrics_targets
            .as_ref()
            .map(|d| std::path::absolute(d).unwrap_or_else(|_| d.clone())),
        ..metrics.clone()
    };
    let manager = ManagerArgs {
        config: config.to_path_buf(),
        out: out.to_path_buf(),
        listen,
        sweep,
        metrics,
    };
    let (run, _) = run_definition(&manager.config, sweep)?;
    let cluster = cluster
        .over(&run.config.cluster)
        .with_context(|| config.display().to_string())?;
    let stop = stop_flag()?;
    evolve::run(
        &run.config,
        &evolve::EvolveOptions {
            manager,
            workers,
            cluster,
            binary: std::env::current_exe()?,
            what: if sweep { "sweep" } else { "evolve" },
        },
        stop,
    )
}

/// The per-job costs of the run in `out` with the most trained species
/// that recorded them (the run `name` first, when it has any), else the
/// reference costs.
fn measured_costs(out: &Path, name: &str) -> Costs {
    let mut folders = vec![out.join(name)];
    if let Ok(entries) = std::fs::read_dir(out) {
        folders.extend(entries.filter_map(|e| e.ok()).map(|e| e.path()));
    }
    let mut best: Option<(usize, Costs)> = None;
    for (i, dir) in folders.iter().enumerate() {
        if !store::store_path(dir).exists() {
            continue;
        }
        let Ok(snap) = store::open_run(dir).and_then(|s| Snapshot::read(&s)) else {
            continue;
        };
        let what = format!("measured by run {}", dir.display());
        if let Some(c) = Costs::measured(&snap.species, &snap.jobs, &what) {
            // The named run wins whenever it measured anything.
            let n = if i == 0 {
                usize::MAX
            } else {
                snap.species.len()
            };
            if best.as_ref().is_none_or(|(m, _)| n > *m) {
                best = Some((n, c));
            }
        }
    }
    best.map_or_else(Costs::reference, |(_, c)| c)
}

/// `pedigree evolve`.
pub fn evolve(args: &EvolveArgs) -> Result<i32> {
    if args.dry_run {
        let cfg = EvolveConfig::from_file(&args.config)?;
        let workers = args.workers.unwrap_or(cfg.workers);
        let plan = estimate::evolution_plan(&cfg);
        print!(
            "{}",
            estimate::text(
                &format!(
                    "evolution {} (at most: breeding depends on the scores)",
                    cfg.name
                ),
                &plan,
                &measured_costs(&args.out, &cfg.name),
                workers
            )
        );
        return Ok(0);
    }
    run_here(
        &args.config,
        &args.out,
        args.listen.clone(),
        args.workers,
        &args.cluster,
        false,
        &args.metrics,
    )
}

/// `pedigree sweep`.
pub fn sweep(args: &SweepArgs) -> Result<i32> {
    if args.dry_run {
        let cfg = SweepConfig::from_file(&args.config)?;
        let workers = args.workers.unwrap_or(cfg.workers);
        print!(
            "{}",
            estimate::text(
                &format!(
                    "sweep {} ({} families × {} arms × {} seeds)",
                    cfg.name,
                    cfg.families.len(),
                    cfg.arms().len(),
                    cfg.seeds.len()
                ),
                &estimate::sweep_plan(&cfg),
                &measured_costs(&args.out, &cfg.name),
                workers
            )
        );
        return Ok(0);
    }
    if args.report {
        let cfg = SweepConfig::from_file(&args.config)?;
        let dir = args.out.join(&cfg.name);
        let store = store::open_run(&dir)?;
        record_missing(&dir, &store, &cfg.job.env, "warning")?;
        let report = pedigree_report::sweep::write(&dir, &store, &cfg)?;
        eprintln!("sweep: report written to {}", report.display());
        return Ok(0);
    }
    run_here(
        &args.config,
        &args.out,
        args.listen.clone(),
        args.workers,
        &args.cluster,
        true,
        &args.metrics,
    )
}

/// `pedigree manager`: runs the manager, then writes the report of a
/// completed run (the sweep's or the evolution's).
pub fn manager(args: &ManagerArgs) -> Result<()> {
    // The config is read once: the report describes the run that ran.
    let (run, sweep) = run_definition(&args.config, args.sweep)?;
    let env = run.config.job.env.clone();
    let stop = stop_flag()?;
    let _endpoint = pedigree_monitor::Endpoint::serve(
        &args.metrics,
        &pedigree_monitor::Identity {
            role: "manager",
            id: run.config.name.to_string(),
            scope: ("pedigree_run", run.config.name.to_string()),
        },
    )?;
    let opts = manager::ManagerOptions {
        out: args.out.clone(),
        listen: args.listen.clone(),
    };
    let Some(dir) = manager::run(run, &opts, stop)? else {
        return Ok(());
    };
    let store = store::open_run(&dir)?;
    record_missing(&dir, &store, &env, "manager")?;
    let report = match &sweep {
        Some(cfg) => pedigree_report::sweep::write(&dir, &store, cfg)?,
        None => report::write(&dir, &store)?,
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
    let dir = args.dir.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(&args.run).join("workers").join(
            args.id
                .as_ref()
                .map(|id| id.to_string())
                .unwrap_or_else(|| format!("pid{}", std::process::id())),
        )
    });
    worker::run(
        worker::WorkerOptions {
            args: args.clone(),
            dir,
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
        let submissions = slurm::submissions(&args.run)?;
        if !submissions.is_empty() {
            let slurm: Vec<_> = submissions
                .iter()
                .map(|s| match slurm::tasks(&s.job_id) {
                    Ok(tasks) => serde_json::json!({
                        "job_id": s.job_id, "workers": s.workers, "tasks": tasks,
                    }),
                    Err(e) => serde_json::json!({
                        "job_id": s.job_id, "workers": s.workers, "error": format!("{e:#}"),
                    }),
                })
                .collect();
            v["slurm"] = serde_json::Value::Array(slurm);
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", snapshot::status_text(&snap));
        for line in slurm::status_lines(&args.run)? {
            println!("{line}");
        }
    }
    Ok(())
}

/// Records the best species' episodes the report does not have yet; a
/// missing one is a warning (prefixed `who: `), never an error.
fn record_missing(
    run: &Path,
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

/// Arguments of `pedigree report`.
#[derive(clap::Args)]
pub struct ReportArgs {
    /// Run folder (runs/<name>), an evolution's or a sweep's.
    run: PathBuf,
    /// Open report/index.html in a browser (xdg-open) where there is one.
    #[arg(long)]
    open: bool,
    /// Do not record the episodes of best species the report lacks.
    #[arg(long)]
    no_record: bool,
}

/// `pedigree report`: (re)writes a run's report/ from its store, an
/// evolution's or a sweep's as the store says, and prints the path of
/// its index.html.
pub fn report_cmd(args: &ReportArgs) -> Result<()> {
    let store = store::open_run(&args.run)?;
    if !args.no_record {
        record_missing_for_stored(&args.run, &store)?;
    }
    let dir = match pedigree_report::sweep::stored_config(&args.run, &store)? {
        Some(sweep) => pedigree_report::sweep::write(&args.run, &store, &sweep)?,
        None => report::write(&args.run, &store)?,
    };
    let index = std::path::absolute(dir.join("index.html"))?;
    println!("{}", index.display());
    if args.open {
        // Detached: the browser outlives this command.
        let opened = std::process::Command::new("xdg-open")
            .arg(&index)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn();
        if opened.is_err() {
            eprintln!("report: no browser here (xdg-open); open the path above in one");
        }
    }
    Ok(())
}

/// [`record_missing`] in the env of the config the run's store holds.
fn record_missing_for_stored(run: &Path, store: &store::Store) -> Result<()> {
    let text = store
        .meta("config")?
        .ok_or_else(|| anyhow!("{}: the store holds no config", run.display()))?;
    let cfg: EvolveConfig =
        toml::from_str(&text).map_err(|e| anyhow!("{}: the stored config: {e}", run.display()))?;
    record_missing(run, store, &cfg.job.env, "warning")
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
        record_missing_for_stored(&args.run, &store)?;
        let dir = report::write(&args.run, &store)?;
        eprintln!("report written to {}", dir.display());
    }
    Ok(())
}
