//! `pedigree rollout`: a random policy on the configured terrains.

use std::time::Instant;

use anyhow::{Context, Result};
use pedigree_sim::{render, StepOutputs, VecEnv};
use rand::{Rng, SeedableRng};

use crate::RolloutArgs;

/// Runs the rollout and writes `summary.json` and one PNG per terrain.
pub fn run(args: &RolloutArgs) -> Result<()> {
    let mut cfg = crate::load_config(args.config.as_ref())?;
    if !args.terrain.is_empty() {
        cfg.terrains = args.terrain.clone();
    }
    if let Some(n) = args.envs {
        cfg.num_envs = n;
    }
    let steps = (args.seconds / cfg.policy_dt()).round().max(1.0) as usize;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut env = VecEnv::new(cfg.clone())?;
    let (b, d, a) = (env.num_envs(), env.obs_dim(), env.action_dim());
    println!(
        "rollout: {b} envs on {} terrain(s), {steps} policy steps each ({} s), obs {d}, actions {a}, layout hash {:016x}",
        cfg.terrains.len(),
        args.seconds,
        env.layout().hash()
    );
    let mut out = StepOutputs::for_env(&env);
    let mut actions = vec![0.0; b * a];
    let mut rng = rand::rngs::StdRng::seed_from_u64(cfg.seed);
    let mut total_reward = 0.0f64;
    let (mut fetches, mut ended, mut nan) = (0u64, 0u64, 0u64);
    let start = Instant::now();
    let report_every = (steps / 10).max(1);
    for step in 0..steps {
        actions
            .iter_mut()
            .for_each(|x| *x = rng.random_range(-1.0..=1.0));
        let s = env.step(&actions, out.buffers())?;
        total_reward += out.reward.iter().map(|&r| r as f64).sum::<f64>();
        fetches += s.fetches as u64;
        ended += s.episodes_ended as u64;
        nan += s.nan_resets as u64;
        if (step + 1) % report_every == 0 {
            let el = start.elapsed().as_secs_f64();
            eprintln!(
                "  step {:>5}/{steps}  {:>7.0} env steps/s  episodes ended {ended}  fetches {fetches}",
                step + 1,
                ((step + 1) * b) as f64 / el
            );
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    let scores = env.terrain_scores();
    println!(
        "\n{:<24} {:>5} {:>10} {:>10} {:>12} {:>9}",
        "terrain", "envs", "median d", "mean d", "fetch/ep", "episodes"
    );
    for s in &scores {
        println!(
            "{:<24} {:>5} {:>10.2} {:>10.2} {:>12.2} {:>9}",
            s.genome.to_string(),
            s.envs,
            s.median_distance,
            s.mean_distance,
            s.fetches_per_episode,
            s.episodes
        );
    }
    for (t, g) in cfg.terrains.iter().enumerate() {
        let env0 = env.envs().iter().find(|e| e.terrain_id() as usize == t);
        if let Some(e) = env0 {
            let path = args.out.join(format!("terrain_{t}_{}.png", g.kind.name()));
            render::render(e.map(), e.curriculum().distance(), 2).write_png(&path)?;
            println!("picture: {}", path.display());
        }
    }
    let summary = serde_json::json!({
        "envs": b,
        "policy_steps": steps,
        "env_steps_per_s": (steps * b) as f64 / elapsed,
        "mean_reward_per_step": total_reward / (steps * b) as f64,
        "fetches": fetches,
        "episodes_ended": ended,
        "nan_resets": nan,
        "obs_layout_hash": format!("{:016x}", env.layout().hash()),
        "terrains": scores,
        "per_env": env.envs().iter().map(|e| serde_json::json!({
            "terrain_id": e.terrain_id(),
            "distance": e.curriculum().distance(),
            "episodes": e.stats().episodes,
            "fetches": e.stats().fetches,
            "last_episode_fetches": e.stats().last_episode_fetches,
            "nan_resets": e.stats().nan_resets,
        })).collect::<Vec<_>>(),
    });
    let path = args.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("writing {}", path.display()))?;
    println!(
        "{:.0} env steps/s, mean reward/step {:.4}, {nan} non-finite resets → {}",
        (steps * b) as f64 / elapsed,
        total_reward / (steps * b) as f64,
        path.display()
    );
    Ok(())
}
