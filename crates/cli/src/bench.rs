//! `pedigree bench sim` and `pedigree bench joints`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use pedigree_proto::{JointModel, PdLaw, TerrainGenome, TerrainKind};
use pedigree_sim::{StepOutputs, VecEnv};
use rand::{Rng, SeedableRng};

/// Arguments of `pedigree bench sim`.
#[derive(clap::Args)]
pub struct SimArgs {
    /// Number of envs in the VecEnv.
    #[arg(long, default_value_t = 16)]
    envs: usize,
    /// Threads the VecEnv steps its worlds on.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Pups per rapier world (default: the config's
    /// `physics.pups_per_world`); must divide `--envs`.
    #[arg(long)]
    pups_per_world: Option<u32>,
    /// Where the PD law runs (default: the config's `robot.pd_law`).
    #[arg(long, value_parser = parse_pd_law)]
    pd_law: Option<PdLaw>,
    /// Each motor on a joint of its own (`physics.motors_apart`; implicit
    /// law, impulse joints).
    #[arg(long)]
    motors_apart: bool,
    /// Terrain, as kind[:difficulty[:seed]].
    #[arg(long, default_value = "rough")]
    terrain: TerrainGenome,
    /// Wall-clock seconds to measure for (after a warm-up).
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Joint model (default: the config's).
    #[arg(long, value_parser = crate::parse_joint_model)]
    joint_model: Option<JointModel>,
    /// Env config TOML.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Outputs and actions for stepping one VecEnv with random actions.
struct Buffers {
    out: StepOutputs,
    actions: Vec<f32>,
}

impl Buffers {
    fn new(env: &VecEnv) -> Buffers {
        Buffers {
            out: StepOutputs::for_env(env),
            actions: vec![0.0; env.num_envs() * env.action_dim()],
        }
    }

    /// Random actions in [-1, 1], then one step.
    fn step_random(
        &mut self,
        env: &mut VecEnv,
        rng: &mut impl Rng,
    ) -> Result<pedigree_sim::StepSummary> {
        self.actions
            .iter_mut()
            .for_each(|x| *x = rng.random_range(-1.0..=1.0));
        Ok(env.step(&self.actions, self.out.buffers())?)
    }
}

/// Measures env steps/s of a single-threaded VecEnv with random actions.
pub fn sim(args: &SimArgs) -> Result<()> {
    let mut cfg = crate::load_config(args.config.as_ref())?;
    cfg.num_envs = args.envs;
    cfg.terrains = vec![args.terrain];
    if let Some(m) = args.joint_model {
        cfg.physics.joint_model = m;
    }
    if let Some(n) = args.pups_per_world {
        cfg.physics.pups_per_world = n;
    }
    if let Some(law) = args.pd_law {
        cfg.robot.pd_law = law;
    }
    cfg.physics.motors_apart |= args.motors_apart;
    let mut env = VecEnv::new(cfg.clone())?;
    env.set_threads(args.threads);
    let mut buf = Buffers::new(&env);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    for _ in 0..25 {
        buf.step_random(&mut env, &mut rng)?;
    }
    let start = Instant::now();
    let mut steps = 0u64;
    let mut nan = 0u64;
    while start.elapsed().as_secs_f64() < args.seconds {
        nan += buf.step_random(&mut env, &mut rng)?.nan_resets as u64;
        steps += 1;
    }
    let elapsed = start.elapsed().as_secs_f64();
    let env_steps = steps * args.envs as u64;
    let env_steps_per_s = env_steps as f64 / elapsed;
    let physics_steps_per_s = env_steps_per_s * cfg.physics.decimation as f64;
    let threads = args.threads.max(1);
    let pd_law = format!("{:?}", cfg.robot.pd_law).to_lowercase();
    let us_per_env_step = 1e6 / env_steps_per_s;
    if args.json {
        let out = serde_json::json!({
            "envs": args.envs,
            "terrain": args.terrain.to_string(),
            "joint_model": format!("{:?}", cfg.physics.joint_model).to_lowercase(),
            "solver_iterations": cfg.physics.solver_iterations,
            "decimation": cfg.physics.decimation,
            "threads": threads,
            "pups_per_world": env.pups_per_world(),
            "pd_law": pd_law,
            "motors_apart": cfg.physics.motors_apart,
            "seconds": elapsed,
            "env_steps": env_steps,
            "env_steps_per_s": env_steps_per_s,
            "env_steps_per_s_per_core": env_steps_per_s / threads as f64,
            "physics_steps_per_s": physics_steps_per_s,
            "us_per_env_step": us_per_env_step,
            "nan_resets": nan,
        });
        println!("{out}");
    } else {
        println!(
            "{} envs on {} ({:?} joints, {pd_law} PD{}, {} per world, {threads} thread(s)): {env_steps_per_s:.0} env steps/s, {physics_steps_per_s:.0} physics steps/s, {us_per_env_step:.1} µs per env step, {nan} non-finite resets",
            args.envs,
            args.terrain,
            cfg.physics.joint_model,
            if cfg.physics.motors_apart {
                " with motors apart"
            } else {
                ""
            },
            env.pups_per_world()
        );
    }
    Ok(())
}

/// Arguments of `pedigree bench joints`.
#[derive(clap::Args)]
pub struct JointsArgs {
    /// Physics steps per terrain and model.
    #[arg(long, default_value_t = 10_000)]
    steps: u32,
    /// Terrain difficulty.
    #[arg(long, default_value_t = 1.0)]
    difficulty: f32,
    /// Env config TOML.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Envs, each with its own random actions: falls and non-finite
    /// resets are then per env (the total ÷ the envs, rounded up), drift
    /// and overshoot the largest of any, µs per env and physics step.
    #[arg(long, default_value_t = 1)]
    envs: u32,
    /// Pups sharing one world (must divide `--envs`).
    #[arg(long, default_value_t = 1)]
    pups_per_world: u32,
    /// Print JSON lines instead of a table.
    #[arg(long)]
    json: bool,
}

/// Runs random actions on every terrain with both joint models and reports
/// speed, non-finite resets, joint anchor drift and limit overshoot.
pub fn joints(args: &JointsArgs) -> Result<()> {
    let base = crate::load_config(args.config.as_ref())?;
    if !args.json {
        println!(
            "{:<16} {:<10} {:>10} {:>8} {:>8} {:>12} {:>14}",
            "terrain", "joints", "µs/phys", "NaN", "falls", "drift (mm)", "overshoot (rad)"
        );
    }
    for kind in TerrainKind::ALL {
        for model in [JointModel::Impulse, JointModel::Multibody] {
            if model == JointModel::Multibody
                && (base.robot.pd_law == PdLaw::Explicit || base.physics.motors_apart)
            {
                // The explicit law, and motors apart, are for impulse
                // joints only.
                continue;
            }
            let mut cfg = base.clone();
            let pups = args.envs.max(1);
            cfg.num_envs = pups as usize;
            cfg.physics.pups_per_world = args.pups_per_world;
            cfg.terrains = vec![TerrainGenome::new(kind, args.difficulty, 1)];
            cfg.physics.joint_model = model;
            let mut env = VecEnv::new(cfg.clone())?;
            let mut buf = Buffers::new(&env);
            let mut rng = rand::rngs::StdRng::seed_from_u64(7);
            let policy_steps = (args.steps / cfg.physics.decimation).max(1);
            let (mut nan, mut falls) = (0u64, 0u64);
            let (mut drift, mut overshoot) = (0.0f32, 0.0f32);
            let mut busy = 0.0f64;
            for _ in 0..policy_steps {
                let t = Instant::now();
                let s = buf.step_random(&mut env, &mut rng)?;
                busy += t.elapsed().as_secs_f64();
                nan += s.nan_resets as u64;
                falls += buf.out.terminated.iter().map(|&d| d as u64).sum::<u64>();
                for (i, e) in env.envs().iter().enumerate() {
                    drift = drift.max(e.robot().max_anchor_drift(env.world_of(i)));
                    for (q, j) in e.joint_positions().iter().zip(&env.robot().joints) {
                        overshoot = overshoot.max(q - j.upper).max(j.lower - q);
                    }
                }
            }
            let us = busy * 1e6 / (policy_steps * cfg.physics.decimation * pups) as f64;
            // Per env, rounded up: one fall among 16 envs still shows.
            let (nan, falls) = (nan.div_ceil(pups as u64), falls.div_ceil(pups as u64));
            let model_name = format!("{model:?}").to_lowercase();
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({
                        "terrain": kind.name(), "difficulty": args.difficulty, "joint_model": model_name,
                        "physics_steps": policy_steps * cfg.physics.decimation,
                        "us_per_physics_step": us, "nan_resets": nan, "terminations": falls,
                        "max_anchor_drift_m": drift, "max_limit_overshoot_rad": overshoot,
                    })
                );
            } else {
                println!(
                    "{:<16} {:<10} {:>10.1} {:>8} {:>8} {:>12.2} {:>14.4}",
                    kind.name(),
                    model_name,
                    us,
                    nan,
                    falls,
                    drift * 1000.0,
                    overshoot.max(0.0)
                );
            }
        }
    }
    Ok(())
}

fn parse_pd_law(s: &str) -> Result<PdLaw, String> {
    match s {
        "implicit" => Ok(PdLaw::Implicit),
        "explicit" => Ok(PdLaw::Explicit),
        other => Err(format!("{other:?}: expected implicit or explicit")),
    }
}
