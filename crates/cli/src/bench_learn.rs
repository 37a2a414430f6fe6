//! `pedigree bench learn`: the learner's update throughput (samples/s
//! through the real PPO + BC update: forward, backward, gradient clip, Adam)
//! and its no-grad inference latency per batch of 64 envs.
//! `tests/bench/torch_mlp.py` times the same network and minibatches in
//! PyTorch-Python and prints the ratio.

use std::time::Instant;

use anyhow::{bail, Result};
use pedigree_learn::{ActorCritic, Ppo, RolloutStorage};
use pedigree_proto::{PolicyConfig, PpoConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor};

/// Arguments of `pedigree bench learn`.
#[derive(clap::Args)]
pub struct LearnArgs {
    /// Observation size (169 = the pup's).
    #[arg(long, default_value_t = 169)]
    obs: usize,
    /// Action size.
    #[arg(long, default_value_t = 12)]
    actions: usize,
    /// Hidden sizes of actor and critic, comma-separated.
    #[arg(long, default_value = "256,128,64", value_delimiter = ',')]
    hidden: Vec<usize>,
    /// Envs N of the rollout.
    #[arg(long, default_value_t = 64)]
    envs: usize,
    /// Steps per env T of the rollout.
    #[arg(long, default_value_t = 24)]
    steps: usize,
    /// Minibatches per epoch (minibatch = N·T / this).
    #[arg(long, default_value_t = 4)]
    minibatches: usize,
    /// Epochs per update.
    #[arg(long, default_value_t = 5)]
    epochs: usize,
    /// Torch intra-op threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Seconds to measure each figure for.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Inference batch size.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Runs the benchmark.
pub fn learn(args: &LearnArgs) -> Result<()> {
    if args.minibatches == 0 || args.minibatches > args.envs * args.steps {
        bail!("--minibatches must be between 1 and envs × steps");
    }
    tch::set_num_threads(args.threads as i32);
    tch::manual_seed(0);
    let cfg = PolicyConfig {
        actor_hidden: args.hidden.clone(),
        critic_hidden: args.hidden.clone(),
        ..PolicyConfig::default()
    };
    let (d, a) = (args.obs, args.actions);
    let policy = ActorCritic::new(&cfg, d, a, Device::Cpu);
    let ppo = PpoConfig {
        steps_per_env: args.steps,
        epochs: args.epochs,
        minibatches: args.minibatches,
        ..PpoConfig::default()
    };
    let mut learner = Ppo::new(policy, ppo);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut storage = RolloutStorage::new(args.steps, args.envs, d, a);
    let mut fill = |v: &mut Vec<f32>, lo: f32, hi: f32| {
        v.iter_mut().for_each(|x| *x = rng.random_range(lo..hi));
    };
    fill(&mut storage.obs, -1.0, 1.0);
    fill(&mut storage.actions, -1.0, 1.0);
    fill(&mut storage.log_probs, -20.0, -10.0);
    fill(&mut storage.mu, -0.1, 0.1);
    fill(&mut storage.sigma, 0.9, 1.1);
    fill(&mut storage.values, -1.0, 1.0);
    fill(&mut storage.returns, -1.0, 1.0);
    fill(&mut storage.advantages, -1.0, 1.0);
    fill(&mut storage.expert_mu, -0.1, 0.1);
    fill(&mut storage.expert_sigma, 0.4, 0.6);
    storage.label_mask.fill(1.0);
    let mut rng = ChaCha8Rng::seed_from_u64(1);

    // Update: whole PPO updates (epochs × minibatches steps each).
    learner.update(&storage, 0.5, &mut rng);
    let start = Instant::now();
    let mut updates = 0u64;
    while start.elapsed().as_secs_f64() < args.seconds || updates < 2 {
        learner.update(&storage, 0.5, &mut rng);
        updates += 1;
    }
    let update_s = start.elapsed().as_secs_f64();
    let samples = updates as f64 * (args.epochs * args.envs * args.steps) as f64;
    let samples_per_s = samples / update_s;
    let minibatch = args.envs * args.steps / args.minibatches;

    // Inference: actor μ, σ and critic value, no gradients, batch of 64.
    let obs = Tensor::randn(
        [args.batch as i64, d as i64],
        (tch::Kind::Float, Device::Cpu),
    );
    let p = &learner.policy;
    let infer = || {
        tch::no_grad(|| {
            let x = p.normalize(&obs);
            let dist = p.dist(&x);
            let v = p.value(&x);
            (dist.mean.double_value(&[0, 0]), v.double_value(&[0]))
        })
    };
    for _ in 0..50 {
        infer();
    }
    let start = Instant::now();
    let mut calls = 0u64;
    while start.elapsed().as_secs_f64() < args.seconds.min(3.0) || calls < 10 {
        infer();
        calls += 1;
    }
    let infer_us = start.elapsed().as_secs_f64() * 1e6 / calls as f64;

    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "impl": "pedigree (tch)",
                "threads": args.threads,
                "obs": d, "actions": a, "hidden": args.hidden,
                "minibatch": minibatch,
                "update_samples_per_s": samples_per_s,
                "adam_step_ms": update_s * 1e3 / (updates as f64 * (args.epochs * args.minibatches) as f64),
                "inference_batch": args.batch,
                "inference_us": infer_us,
            })
        );
    } else {
        println!(
            "pedigree learn bench ({} thread(s)): {d}→{:?}→{a}, minibatch {minibatch}",
            args.threads, args.hidden
        );
        println!("  update     {samples_per_s:>10.0} samples/s");
        println!(
            "  inference  {infer_us:>10.1} µs per batch of {}",
            args.batch
        );
    }
    Ok(())
}
