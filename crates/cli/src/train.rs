//! `pedigree train` and `pedigree eval`: the in-process training loop on a
//! local `VecEnv`, its run folder, progress bar and log.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use pedigree_learn::checkpoint;
use pedigree_learn::log::RunLog;
use pedigree_learn::runner::{evaluate, VecEnvironment};
use pedigree_learn::{ActorCritic, Expert, Learner, Runner, RunnerConfig};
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
    /// Continue the run from its latest checkpoint, or from the manifest given.
    #[arg(long, num_args = 0..=1, default_missing_value = "latest")]
    resume: Option<String>,
    /// `cpu`, or `cuda` (refused when no GPU is visible).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Override `budget.iterations`.
    #[arg(long)]
    iterations: Option<u64>,
    /// Override `budget.max_minutes`.
    #[arg(long)]
    max_minutes: Option<f64>,
}

/// Arguments of `pedigree eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// Checkpoint manifest, or a checkpoints folder (its latest.json).
    checkpoint: PathBuf,
    /// Terrains to evaluate on, as kind:difficulty[:seed].
    #[arg(long, num_args = 1.., required = true)]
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

/// A flag raised by SIGINT or SIGTERM, so training stops at the end of the
/// iteration with a checkpoint; a second signal terminates at once.
fn stop_flag() -> Result<Arc<AtomicBool>> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        // Registered first, so it sees the flag as it was before this signal.
        signal_hook::flag::register_conditional_shutdown(sig, 130, flag.clone())?;
        signal_hook::flag::register(sig, flag.clone())?;
    }
    Ok(flag)
}

fn style() -> ProgressStyle {
    ProgressStyle::with_template("{spinner} it {pos}/{len} [{bar:30}] {msg} ETA {eta}")
        .expect("valid template")
        .progress_chars("=> ")
}

/// `pedigree train`.
pub fn train(args: &TrainArgs) -> Result<()> {
    let mut cfg = TrainConfig::from_file(&args.config)?;
    if let Some(i) = args.iterations {
        cfg.budget.iterations = i;
    }
    if let Some(m) = args.max_minutes {
        cfg.budget.max_minutes = Some(m);
    }
    cfg.validate()
        .map_err(|e| e.in_file(&args.config))
        .context("after command-line overrides")?;
    let dev = device(&args.device)?;
    tch::set_num_threads(cfg.torch_threads as i32);
    let run_dir = args.out.join(&cfg.name);
    let ckpt_dir = run_dir.join("checkpoints");
    let resume_from: Option<PathBuf> = match args.resume.as_deref() {
        None => {
            if ckpt_dir.join("latest.json").exists() {
                bail!(
                    "{} already holds checkpoints: pass --resume to continue that run, or give the job another `name`",
                    run_dir.display()
                );
            }
            None
        }
        Some("latest") => Some(ckpt_dir.join("latest.json")),
        Some(p) => Some(PathBuf::from(p)),
    };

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
    let runner_cfg = RunnerConfig {
        run: cfg.name.clone(),
        schedule: cfg.schedule,
        seed: cfg.seed,
        code_revision: env!("PEDIGREE_GIT_REV").to_string(),
    };
    let (mut runner, elapsed0) = match &resume_from {
        None => {
            tch::manual_seed(cfg.seed as i64);
            let policy = ActorCritic::new(&cfg.policy, spec.obs_dim, spec.action_dim, dev);
            let learner = Learner::new(policy, cfg.ppo.clone());
            (Runner::new(env, learner, experts, runner_cfg)?, 0.0)
        }
        Some(path) => {
            let loaded = checkpoint::load(path, &spec, dev)
                .with_context(|| format!("--resume {}", path.display()))?;
            if loaded.manifest.policy != cfg.policy {
                bail!(
                    "--resume {}: the checkpoint's [policy] differs from {}'s",
                    path.display(),
                    args.config.display()
                );
            }
            let prov = loaded.manifest.provenance.clone();
            let mut learner = Learner::new(loaded.policy, cfg.ppo.clone());
            let train = checkpoint::restore_training(&loaded.manifest, &loaded.path, &mut learner)?;
            if train.ppo != cfg.ppo {
                eprintln!(
                    "warning: [ppo] in {} differs from the checkpoint's; the resumed run uses the file's and will not retrace the original curve",
                    args.config.display()
                );
            }
            let mut runner = Runner::new(env, learner, experts, runner_cfg)?;
            runner.resume(&train, prov.iteration, prov.env_steps)?;
            eprintln!(
                "resuming {} at iteration {} ({} env steps)",
                cfg.name, prov.iteration, prov.env_steps
            );
            (runner, train.elapsed_s)
        }
    };

    std::fs::create_dir_all(&run_dir).with_context(|| run_dir.display().to_string())?;
    checkpoint::write_atomic(
        &run_dir.join("config.toml"),
        toml::to_string_pretty(&cfg)?.as_bytes(),
    )?;
    let resumed_at = resume_from.as_ref().map(|_| runner.iteration());
    let mut log = RunLog::open(&run_dir, resumed_at)?;
    let total = cfg.budget.iterations;
    let bar = ProgressBar::new(total).with_style(style());
    bar.set_position(runner.iteration());
    let on_terminal = !bar.is_hidden();
    let started = Instant::now();
    let batch = runner.batch_size();
    let mut last_ckpt = None;
    let stop = stop_flag()?;
    eprintln!(
        "training {}: {} envs × {} steps per iteration, {} parameters, {} → {}",
        cfg.name,
        runner.env.num_envs(),
        cfg.ppo.steps_per_env,
        runner.learner.policy.num_parameters(),
        args.config.display(),
        run_dir.display()
    );
    while runner.iteration() < total {
        if stop.load(Ordering::Relaxed) {
            eprintln!("interrupted: writing a checkpoint (a second signal stops at once)");
            break;
        }
        let elapsed = elapsed0 + started.elapsed().as_secs_f64();
        if cfg.budget.max_minutes.is_some_and(|m| elapsed >= m * 60.0) {
            eprintln!("time budget reached after {:.1} min", elapsed / 60.0);
            break;
        }
        if cfg
            .budget
            .env_steps
            .is_some_and(|s| runner.env_steps() >= s)
        {
            eprintln!("env-step budget reached");
            break;
        }
        let rep = runner.iterate()?;
        log.log(rep.iteration, &rep.scalars(batch))?;
        let msg = format!(
            "{:.0} steps/s  reward {:+.3}  score {:.2} m  w {:.3}",
            rep.steps_per_s(batch),
            rep.mean_reward,
            rep.score,
            rep.update.bc_weight
        );
        bar.set_position(rep.iteration);
        bar.set_message(msg.clone());
        if !on_terminal && (rep.iteration % 10 == 0 || rep.iteration == 1) {
            eprintln!(
                "it {}/{total}  {:.1} min  {msg}",
                rep.iteration,
                (elapsed0 + started.elapsed().as_secs_f64()) / 60.0
            );
        }
        if rep.iteration % cfg.checkpoint_every == 0 {
            let elapsed = elapsed0 + started.elapsed().as_secs_f64();
            last_ckpt = Some(runner.checkpoint(&ckpt_dir, elapsed)?);
        }
    }
    bar.finish_and_clear();
    if last_ckpt
        .as_ref()
        .is_none_or(|_| runner.iteration() % cfg.checkpoint_every != 0)
    {
        let elapsed = elapsed0 + started.elapsed().as_secs_f64();
        last_ckpt = Some(runner.checkpoint(&ckpt_dir, elapsed)?);
    }
    let metrics = runner.env.metrics();
    println!(
        "{}: {} iterations, {} env steps in {:.1} min; checkpoint {}",
        cfg.name,
        runner.iteration(),
        runner.env_steps(),
        (elapsed0 + started.elapsed().as_secs_f64()) / 60.0,
        last_ckpt.expect("written above").display()
    );
    for (k, v) in metrics {
        println!("  {k} = {v:.3}");
    }
    println!(
        "  log: {} and {}",
        log.csv_path().display(),
        log.tb_path().display()
    );
    Ok(())
}

/// `pedigree eval`.
pub fn eval(args: &EvalArgs) -> Result<()> {
    let mut env_cfg = crate::load_config(args.env.as_ref())?;
    if args.envs_per_terrain == 0 || args.episodes == 0 {
        bail!("--envs-per-terrain and --episodes must be at least 1");
    }
    env_cfg.terrains = args.terrains.clone();
    env_cfg.num_envs = args.terrains.len() * args.envs_per_terrain;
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
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "checkpoint": loaded.path,
                "iteration": loaded.manifest.provenance.iteration,
                "deterministic": !args.stochastic,
                "mean_step_reward": mean_reward,
                "terrains": rows,
            }))?
        );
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
