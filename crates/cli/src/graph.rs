//! The process-graph subcommands: `launch`, `learn`, `sim`, `expert`, `top`
//! and `ipc` (wiring only; the bodies are in `pedigree-actors`).

use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use pedigree_actors::{expert, ipc, launcher, learner, sim, top};
use pedigree_learn::session::stop_flag;

use pedigree_monitor::{Endpoint, Identity};
use pedigree_proto::commands::{
    ExpertArgs, IpcCleanArgs, LaunchArgs, LearnArgs, MetricsArgs, SimArgs,
};
use pedigree_proto::Name;

/// The Prometheus endpoint of a job's process, when asked for; one that
/// cannot serve says so and goes on (see [`Endpoint::serve_or_warn`]).
fn job_endpoint(
    args: &MetricsArgs,
    role: &'static str,
    id: String,
    job: &Name,
) -> Option<Endpoint> {
    Endpoint::serve_or_warn(
        args,
        &Identity {
            role,
            id,
            scope: ("pedigree_job", job.to_string()),
        },
    )
}

fn parse_list(s: &str) -> Result<Vec<usize>, String> {
    if s.trim().is_empty() {
        return Ok(Vec::new());
    }
    s.split(',')
        .map(|x| {
            x.trim()
                .parse::<usize>()
                .map_err(|_| format!("`{x}` is not an index"))
        })
        .collect()
}

/// Arguments of `pedigree top`.
#[derive(clap::Args)]
pub struct TopArgs {
    /// Job to watch.
    #[arg(long)]
    job: Name,
    /// Print one table (after listening for `--collect` seconds) and exit.
    #[arg(long)]
    once: bool,
    /// With --once: JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Refresh period, s.
    #[arg(long, default_value_t = 1.0)]
    interval: f64,
    /// With --once: how long to listen, s (records come once a second).
    #[arg(long, default_value_t = 1.5)]
    collect: f64,
}

/// `pedigree ipc`.
#[derive(clap::Subcommand)]
pub enum IpcCommand {
    /// List a job's iceoryx2 services on this host.
    Ls {
        /// The job whose services to list.
        #[arg(long)]
        job: Name,
    },
    /// Remove the shared memory of dead processes; with `--job`, also
    /// every service of that job no live process uses.
    Clean(IpcCleanArgs),
}

/// `pedigree launch`.
pub fn launch(args: &LaunchArgs) -> Result<i32> {
    let stop = stop_flag()?;
    launcher::run(
        &launcher::LaunchOptions {
            args: args.clone(),
            binary: std::env::current_exe()?,
        },
        stop,
    )
}

/// `pedigree learn`.
pub fn learn(args: &LearnArgs) -> Result<()> {
    let stop = stop_flag()?;
    let _endpoint = job_endpoint(&args.metrics, "learner", "0".into(), &args.job);
    learner::run(
        &learner::LearnerOptions {
            job: args.job.clone(),
            config: args.config.clone(),
            dir: args.dir.clone(),
            expect_sims: args.expect_sims,
            resume: args.run.resume.clone(),
            device: crate::train::device(&args.run.device)?,
            code_revision: env!("PEDIGREE_GIT_REV").to_string(),
            iterations: args.run.iterations,
            max_minutes: args.run.max_minutes,
        },
        stop,
    )
}

/// `pedigree sim`.
pub fn sim(args: &SimArgs) -> Result<()> {
    let stop = stop_flag()?;
    if args.envs == 0 {
        return Err(anyhow!("--envs must be at least 1"));
    }
    let id = args.id.unwrap_or_else(std::process::id);
    let _endpoint = job_endpoint(&args.metrics, "sim", id.to_string(), &args.job);
    sim::run(
        &sim::SimOptions {
            job: args.job.clone(),
            id,
            envs: args.envs,
            lanes: args.lanes,
            terrain_indices: parse_list(&args.terrain_index)
                .map_err(|e| anyhow!("--terrain-index: {e}"))?,
            terrain_names: args.terrain.clone(),
            config: args.config.clone(),
            env_override: args.env.clone(),
            metrics_dir: args.metrics_dir.clone(),
            connect_timeout: Duration::from_secs_f64(args.connect_timeout),
        },
        stop,
    )
}

/// `pedigree expert`.
pub fn expert(args: &ExpertArgs) -> Result<()> {
    let stop = stop_flag()?;
    let _endpoint = job_endpoint(&args.metrics, "expert", args.index.to_string(), &args.job);
    expert::run(
        &expert::ExpertOptions {
            job: args.job.clone(),
            index: args.index,
            checkpoint: args.checkpoint.clone(),
            terrains: parse_list(&args.terrains)
                .map_err(|e| anyhow!("--terrains: {e}"))?
                .into_iter()
                .map(|t| t as u32)
                .collect(),
            metrics_dir: args.metrics_dir.clone(),
            connect_timeout: Duration::from_secs_f64(args.connect_timeout),
        },
        stop,
    )
}

/// `pedigree top`.
pub fn top(args: &TopArgs) -> Result<()> {
    top::run(
        &args.job,
        args.once,
        args.json,
        Duration::from_secs_f64(args.interval),
        Duration::from_secs_f64(args.collect),
    )
}

/// `pedigree ipc`.
pub fn ipc_cmd(cmd: &IpcCommand) -> Result<()> {
    match cmd {
        IpcCommand::Ls { job } => {
            for s in ipc::job_services(job) {
                println!("{s}");
            }
        }
        IpcCommand::Clean(IpcCleanArgs { job: None, .. }) => {
            println!("cleaned {} dead node(s)", ipc::clean_dead_nodes())
        }
        IpcCommand::Clean(IpcCleanArgs {
            job: Some(job),
            wait_s,
        }) => {
            let deadline = Instant::now() + Duration::from_secs_f64(wait_s.max(0.0));
            let mut r = ipc::reap_job_services(job, Duration::ZERO)?;
            while !r.in_use.is_empty() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(200));
                let again = ipc::reap_job_services(job, Duration::ZERO)?;
                r.dead_nodes += again.dead_nodes;
                r.orphans.extend(again.orphans);
                r.half_made.extend(again.half_made);
                r.in_use = again.in_use;
            }
            println!(
                "cleaned {} dead node(s); job {job}: removed {} orphaned and {} half-made service(s){}",
                r.dead_nodes,
                r.orphans.len(),
                r.half_made.len(),
                if r.in_use.is_empty() {
                    String::new()
                } else {
                    format!("; in use by live processes: {}", r.in_use.join(", "))
                }
            );
            for s in r.orphans.iter().chain(&r.half_made) {
                println!("  removed {s}");
            }
        }
    }
    Ok(())
}
