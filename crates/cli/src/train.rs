//! `pedigree train` and `pedigree eval`: the in-process training loop on a
//! local `VecEnv`, its run folder, progress bar and log.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use pedigree_learn::checkpoint;
use pedigree_learn::runner::{evaluate, VecEnvironment};
use pedigree_learn::session::{stop_flag, Session, SessionPlan};
use pedigree_learn::Expert;
use pedigree_proto::{TerrainGenome, TrainConfig};
use tch::Device;

use crate::sim_env::SimEnv;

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
}

/// What every command that trains takes beside its job file (`train`,
/// `launch`, `learn`).
#[derive(clap::Args, Clone)]
pub struct RunArgs {
    /// Continue the run from its latest checkpoint, or from the manifest given.
    #[arg(long, num_args = 0..=1, default_missing_value = "latest")]
    pub resume: Option<String>,
    /// `cpu`, or `cuda` (refused when no GPU is visible).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Override `budget.iterations`.
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Override `budget.max_minutes`.
    #[arg(long)]
    pub max_minutes: Option<f64>,
}

/// Arguments of `pedigree eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// Checkpoint manifest, or a checkpoints folder (its latest.json).
    checkpoint: PathBuf,
    /// Terrains to evaluate on, as kind:difficulty[:seed] (default: the
    /// `terrains` of the `--env` file, which may carry full genomes).
    #[arg(long, num_args = 1..)]
    terrains: Vec<TerrainGenome>,
    /// Envs per terrain.
    #[arg(long, default_value_t = 8)]
    envs_per_terrain: usize,
    /// Episodes per env (of `task.episode_s`).
    #[arg(long, default_value_t = 3)]
    episodes: usize,
    /// Sample actions instead of taking the policy mean.
    #[arg(long)]
    stochastic: bool,
    /// Env config TOML for everything but terrains and env count (default:
    /// the embedded default, which is what `pedigree train` jobs start from).
    #[arg(long)]
    env: Option<PathBuf>,
    /// Seed of the eval envs.
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Write the JSON to this file (atomically) instead of stdout.
    #[arg(long, requires = "json")]
    out: Option<PathBuf>,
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
    let dev = device(&args.run.device)?;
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
        let loaded = checkpoint::load(&e.checkpoint, &spec, dev)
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

/// `pedigree eval`.
pub fn eval(args: &EvalArgs) -> Result<()> {
    let mut env_cfg = crate::load_config(args.env.as_ref())?;
    if args.envs_per_terrain == 0 || args.episodes == 0 {
        bail!("--envs-per-terrain and --episodes must be at least 1");
    }
    if !args.terrains.is_empty() {
        env_cfg.terrains = args.terrains.clone();
    } else if args.env.is_none() {
        bail!("give --terrains, or an --env file whose `terrains` to evaluate on");
    }
    env_cfg.num_envs = env_cfg.terrains.len() * args.envs_per_terrain;
    env_cfg.seed = args.seed;
    env_cfg.validate().map_err(|e| e.in_file("<eval>"))?;
    let steps = env_cfg.episode_steps() as usize * args.episodes;
    let mut env = SimEnv::new(env_cfg, 2)?;
    let loaded = checkpoint::load(&args.checkpoint, &env.spec(), Device::Cpu)
        .with_context(|| format!("checkpoint {}", args.checkpoint.display()))?;
    tch::set_num_threads(1);
    let mean_reward = evaluate(&loaded.policy, &mut env, steps, !args.stochastic, args.seed)?;
    let scores = env.env.terrain_scores();
    if args.json {
        let rows: Vec<_> = scores
            .iter()
            .map(|s| {
                serde_json::json!({
                    "terrain": s.genome.to_string(),
                    "median_distance": s.median_distance,
                    "mean_distance": s.mean_distance,
                    "treats_per_episode": s.fetches_per_episode,
                    "episodes": s.episodes,
                })
            })
            .collect();
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "checkpoint": loaded.path,
            "iteration": loaded.manifest.provenance.iteration,
            "deterministic": !args.stochastic,
            "mean_step_reward": mean_reward,
            "terrains": rows,
        }))?;
        match &args.out {
            Some(path) => pedigree_learn::checkpoint::write_atomic(path, text.as_bytes())?,
            None => println!("{text}"),
        }
        return Ok(());
    }
    println!(
        "{} (iteration {}, {}), {} episodes × {} envs per terrain",
        loaded.path.display(),
        loaded.manifest.provenance.iteration,
        if args.stochastic {
            "sampled"
        } else {
            "policy mean"
        },
        args.episodes,
        args.envs_per_terrain
    );
    println!(
        "{:<28} {:>10} {:>10} {:>12} {:>9}",
        "terrain", "score (m)", "mean d", "treats/ep", "episodes"
    );
    for s in scores {
        println!(
            "{:<28} {:>10.2} {:>10.2} {:>12.2} {:>9}",
            s.genome.to_string(),
            s.median_distance,
            s.mean_distance,
            s.fetches_per_episode,
            s.episodes
        );
    }
    println!("mean step reward {mean_reward:.4}");
    Ok(())
}
