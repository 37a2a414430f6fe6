//! `pedigree train`: the in-process training loop on a local `VecEnv`, its
//! run folder, progress bar and log.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use pedigree_learn::checkpoint;
use pedigree_learn::runner::VecEnvironment;
use pedigree_learn::session::{stop_flag, Session, SessionPlan};
use pedigree_learn::Expert;
use pedigree_monitor::{Endpoint, Identity};
use pedigree_proto::commands::{MetricsArgs, RunArgs};
use pedigree_proto::TrainConfig;
use tch::Device;

use pedigree_eval::SimEnv;

/// Arguments of `pedigree train`.
#[derive(clap::Args)]
pub struct TrainArgs {
    /// Job file (TOML): env, policy, ppo, schedule, budget, experts.
    config: PathBuf,
    /// Where run folders go.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    #[command(flatten)]
    run: RunArgs,
    /// Prometheus metrics endpoint (the training gauges, `pedigree_train_*`).
    #[command(flatten)]
    metrics: MetricsArgs,
}

/// Resolves `--device`.
pub fn device(name: &str) -> Result<Device> {
    match name {
        "cpu" => Ok(Device::Cpu),
        "cuda" => {
            if tch::Cuda::is_available() {
                Ok(Device::Cuda(0))
            } else {
                bail!("--device cuda: no CUDA device is visible to libtorch (use --device cpu)")
            }
        }
        other => bail!("--device `{other}`: expected cpu or cuda"),
    }
}

/// `pedigree train`.
pub fn train(args: &TrainArgs) -> Result<()> {
    let mut cfg = TrainConfig::from_file(&args.config)?;
    if let Some(i) = args.run.iterations {
        cfg.budget.iterations = i;
    }
    if let Some(m) = args.run.max_minutes {
        cfg.budget.max_minutes = Some(m);
    }
    cfg.validate()
        .map_err(|e| e.in_file(&args.config))
        .context("after command-line overrides")?;
    if let Some(why) = cfg.graph_envs_mismatch() {
        eprintln!("warning: {}: {why}", args.config.display());
    }
    let dev = device(&args.run.device)?;
    let _endpoint = Endpoint::serve(
        &args.metrics,
        &Identity {
            role: "learner",
            id: "0".into(),
            scope: ("pedigree_job", cfg.name.to_string()),
        },
    )?;
    tch::set_num_threads(cfg.torch_threads as i32);
    let plan = SessionPlan::new(
        args.out.join(&cfg.name),
        args.run.resume.as_deref(),
        dev,
        env!("PEDIGREE_GIT_REV"),
        &args.config,
    )?;
    let env = SimEnv::new(cfg.env.clone(), cfg.threads)?;
    let spec = env.spec();
    let mut experts = Vec::new();
    for (i, e) in cfg.experts.iter().enumerate() {
        let path = e.manifest(i, &args.config)?;
        let loaded = checkpoint::load(path, &spec, dev)
            .with_context(|| format!("{}: experts[{i}]", args.config.display()))?;
        experts.push(Expert {
            weights_sha256: loaded.manifest.weights.sha256.clone(),
            policy: loaded.policy,
            groups: e.terrains.iter().map(|&t| t as u32).collect(),
        });
    }
    let mut session = Session::open(&cfg, env, experts, Vec::new(), plan)?;
    let stop = stop_flag()?;
    session.run(&stop, |_| {})?;
    Ok(())
}
