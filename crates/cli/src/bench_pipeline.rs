//! `pedigree bench pipeline`: the same envs and policy trained in process
//! (the yardstick) and as the process graph (`pedigree launch`: learner and
//! sim actors over iceoryx2), in the same run; then 1 against 2 sim actors
//! with a small policy, so the learner is not the bottleneck. Prints env
//! steps/s, their ratios and the sims' batch round trip (transport only:
//! publish → actions, less the learner's own service time).

use std::path::Path;
use std::process::Command;

use anyhow::{bail, Result};
use pedigree_learn::log::{column, Metrics};
use pedigree_learn::runner::VecEnvironment;
use pedigree_learn::{ActorCritic, Ppo, RunFolder, Runner, RunnerConfig};
use pedigree_proto::ipc::Role;
use pedigree_proto::{GraphConfig, SimGroupConfig, TrainConfig};
use tch::Device;

use pedigree_eval::SimEnv;

/// Arguments of `pedigree bench pipeline`.
#[derive(clap::Args)]
pub struct PipelineArgs {
    /// Envs per sim actor (and of the in-process run).
    #[arg(long, default_value_t = 32)]
    envs: usize,
    /// Measured iterations per run (after the warm-up ones).
    #[arg(long, default_value_t = 15)]
    iterations: u64,
    /// In-process and graph runs alternate this many times (the machine's
    /// load drifts; the figures pool every round).
    #[arg(long, default_value_t = 2)]
    rounds: usize,
    /// Iterations left out of every figure (start-up, first allocations).
    #[arg(long, default_value_t = 3)]
    warmup: u64,
    /// Hidden sizes of the policy compared in process and as a graph.
    #[arg(long, default_value = "256,128,64", value_delimiter = ',')]
    hidden: Vec<usize>,
    /// Hidden sizes of the policy for the 1-vs-2-actor scaling runs.
    #[arg(long, default_value = "32", value_delimiter = ',')]
    scaling_hidden: Vec<usize>,
    /// Lanes per sim actor in the graph runs (`graph.lanes`): 2 overlaps
    /// the sim's stepping with the learner's serving.
    #[arg(long, default_value_t = 1)]
    lanes: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// A job of `sims` actors × B envs; in process, the same envs step on
/// `sims` threads.
fn job(args: &PipelineArgs, name: &str, hidden: &[usize], sims: usize) -> TrainConfig {
    let mut cfg = TrainConfig {
        name: name.into(),
        seed: 1,
        threads: sims,
        checkpoint_every: 1_000_000,
        ..TrainConfig::default()
    };
    cfg.env.num_envs = args.envs * sims;
    cfg.env.seed = 1;
    cfg.policy.actor_hidden = hidden.to_vec();
    cfg.policy.critic_hidden = hidden.to_vec();
    cfg.budget.iterations = args.warmup + args.iterations;
    cfg.graph = GraphConfig {
        sims: vec![SimGroupConfig {
            count: sims,
            envs: args.envs,
            terrains: Vec::new(),
        }],
        lanes: args.lanes,
        ..GraphConfig::default()
    };
    cfg
}

/// Env steps/s (whole iterations, and collection only) over iterations
/// past the warm-up: (Σ samples / Σ (collect + update), Σ samples / Σ collect).
fn rates(rows: &[(f64, f64, f64)]) -> (f64, f64) {
    let samples: f64 = rows.iter().map(|r| r.0).sum();
    let collect: f64 = rows.iter().map(|r| r.1).sum();
    let update: f64 = rows.iter().map(|r| r.2).sum();
    (samples / (collect + update), samples / collect)
}

fn in_process(args: &PipelineArgs, cfg: &TrainConfig) -> Result<Vec<(f64, f64, f64)>> {
    tch::set_num_threads(1);
    tch::manual_seed(cfg.seed as i64);
    let env = SimEnv::new(cfg.env.clone(), cfg.threads)?;
    let spec = env.spec();
    let policy = ActorCritic::new(&cfg.policy, spec.obs_dim, spec.action_dim, Device::Cpu);
    let mut runner = Runner::new(
        env,
        Ppo::new(policy, cfg.ppo.clone()),
        Vec::new(),
        RunnerConfig {
            run: cfg.name.clone(),
            schedule: cfg.schedule,
            seed: cfg.seed,
            code_revision: String::new(),
            external_parents: Vec::new(),
        },
    )?;
    let mut rows = Vec::new();
    for i in 0..cfg.budget.iterations {
        let rep = runner.iterate()?;
        if i >= args.warmup {
            rows.push((rep.samples as f64, rep.collect_s, rep.update_s));
        }
    }
    Ok(rows)
}

struct GraphRun {
    /// (samples, collect s, update s) per measured iteration.
    rows: Vec<(f64, f64, f64)>,
    collect_steps_per_s: f64,
    rtt_p50_us: f64,
    rtt_p99_us: f64,
}

fn graph(args: &PipelineArgs, cfg: &TrainConfig, dir: &Path, run: usize) -> Result<GraphRun> {
    let path = dir.join(format!("{}.toml", cfg.name));
    std::fs::write(&path, toml::to_string(cfg)?)?;
    let log = dir.join(format!("{}.log", cfg.name));
    let out = dir.join("runs");
    let f = std::fs::File::create(&log)?;
    let job = format!("{}-{}-{run}", cfg.name, std::process::id());
    let status = Command::new(std::env::current_exe()?)
        .arg("launch")
        .arg(&path)
        .arg("--job")
        .arg(&job)
        .arg("--out")
        .arg(&out)
        .stdout(f.try_clone()?)
        .stderr(f)
        .status()?;
    if !status.success() {
        bail!(
            "the process graph failed ({status}); its log:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
    }
    let folder = RunFolder::of_graph_job(&out, &cfg.name, &job);
    let csv = folder.metrics_csv();
    let skip = args.warmup as usize;
    let log = Metrics::read(&csv)?;
    let samples = log.require(column::ENV_STEPS)?;
    let collect = log.require(column::COLLECT_S)?;
    let update = log.require(column::UPDATE_S)?;
    let rows: Vec<(f64, f64, f64)> = (skip..samples.len())
        .map(|i| (samples[i] - samples[i - 1].max(0.0), collect[i], update[i]))
        .collect();
    let (_, collect_steps_per_s) = rates(&rows);
    // Every sim's per-second p50 and p99, pooled (medians of the windows).
    let (mut p50, mut p99) = (Vec::new(), Vec::new());
    for plan in cfg.sim_actors() {
        let m = Metrics::read(&folder.process_metrics_csv(Role::Sim.name(), plan.id))?;
        p50.extend(
            m.require("rtt_p50_us")?
                .into_iter()
                .filter(|x| x.is_finite()),
        );
        p99.extend(
            m.require("rtt_p99_us")?
                .into_iter()
                .filter(|x| x.is_finite()),
        );
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            f64::NAN
        } else {
            v[v.len() / 2]
        }
    };
    Ok(GraphRun {
        rows,
        collect_steps_per_s,
        rtt_p50_us: median(p50),
        rtt_p99_us: median(p99),
    })
}

/// The bare iceoryx2 round trip (p50, p99 µs) between this process and a
/// `bench pong` child, with an obs batch's payload size, each side working
/// between messages about as long as the sim and the learner do
/// (`sim_us`, `learner_us` per batch).
fn floor(args: &PipelineArgs, sim_us: u64, learner_us: u64) -> Result<(f64, f64)> {
    let layout = pedigree_sim::VecEnv::layout_of(&pedigree_proto::EnvConfig::default())?;
    let bytes = pedigree_proto::ipc::BatchLayout {
        envs: args.envs,
        obs_dim: layout.obs_dim(),
    }
    .bytes();
    let tag = format!("bench-pingpong-{}", std::process::id());
    let mut server = Command::new(std::env::current_exe()?)
        .args([
            "bench",
            "pong",
            "--tag",
            &tag,
            "--bytes",
            &bytes.to_string(),
        ])
        .arg(format!("--busy-us={sim_us}"))
        .spawn()?;
    let r = pedigree_actors::pingpong::ping(
        &tag,
        bytes,
        1000,
        std::time::Duration::from_micros(learner_us),
        std::time::Duration::from_micros(sim_us),
    );
    let _ = server.kill();
    let _ = server.wait();
    r
}

/// Runs the benchmark.
pub fn pipeline(args: &PipelineArgs) -> Result<()> {
    if args.iterations == 0 || args.envs == 0 || args.warmup == 0 {
        bail!("--iterations, --warmup and --envs must be at least 1");
    }
    let dir = tempfile::tempdir()?;
    let mut pairs = Vec::new();
    for actors in [1, 2] {
        let cfg = job(
            args,
            &format!("bench-pipeline-{actors}"),
            &args.hidden,
            actors,
        );
        let (mut inproc_rows, mut graph_rows) = (Vec::new(), Vec::new());
        let mut last = None;
        for round in 0..args.rounds.max(1) {
            eprintln!(
                "{actors} core(s), round {}: in process ({} envs on {actors} thread(s)), then as a graph ({actors} sim actor(s) × {}) …",
                round + 1,
                cfg.env.num_envs,
                args.envs
            );
            inproc_rows.extend(in_process(args, &cfg)?);
            let run = graph(args, &cfg, dir.path(), round)?;
            graph_rows.extend(run.rows.iter().copied());
            last = Some(run);
        }
        let last = last.expect("at least one round");
        let (inproc, inproc_collect) = rates(&inproc_rows);
        let (graph_steps, graph_collect) = rates(&graph_rows);
        pairs.push(serde_json::json!({
            "sim_actors": actors,
            "envs": cfg.env.num_envs,
            "in_process_steps_per_s": inproc,
            "in_process_collect_steps_per_s": inproc_collect,
            "graph_steps_per_s": graph_steps,
            "graph_collect_steps_per_s": graph_collect,
            "graph_over_in_process": graph_steps / inproc,
            "rtt_p50_us": last.rtt_p50_us,
            "rtt_p99_us": last.rtt_p99_us,
        }));
    }
    eprintln!(
        "scaling: 1 and 2 sim actors × {} envs, policy {:?} …",
        args.envs, args.scaling_hidden
    );
    let small1 = graph(
        args,
        &job(args, "bench-scale-1", &args.scaling_hidden, 1),
        dir.path(),
        0,
    )?;
    let small2 = graph(
        args,
        &job(args, "bench-scale-2", &args.scaling_hidden, 2),
        dir.path(),
        0,
    )?;
    eprintln!("bare iceoryx2 ping-pong …");
    // Per-batch work of each side in the 1-actor graph: the sim's step and
    // the learner's share of a collection step (about 4:1 here).
    let collect = pairs[0]["graph_collect_steps_per_s"]
        .as_f64()
        .unwrap_or(1.0);
    let per_step_s = args.envs as f64 / collect.max(1e-9);
    let sim_us = (1e6 * per_step_s * 0.8) as u64;
    let learner_us = (1e6 * per_step_s * 0.2) as u64;
    let (floor50, floor99) = floor(args, sim_us, learner_us)?;
    let scaling = small2.collect_steps_per_s / small1.collect_steps_per_s;
    let report = serde_json::json!({
        "envs_per_actor": args.envs,
        "hidden": args.hidden,
        "iterations": args.iterations,
        "rounds": args.rounds,
        "pairs": pairs,
        "bare_pingpong_p50_us": floor50,
        "bare_pingpong_p99_us": floor99,
        "bare_pingpong_work_us": [sim_us, learner_us],
        "scaling_hidden": args.scaling_hidden,
        "one_actor_collect_steps_per_s": small1.collect_steps_per_s,
        "two_actors_collect_steps_per_s": small2.collect_steps_per_s,
        "two_over_one_actor": scaling,
        "two_actor_rtt_p50_us": small2.rtt_p50_us,
        "two_actor_rtt_p99_us": small2.rtt_p99_us,
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "policy {:?}, {} envs per actor, {} measured iterations × {} rounds",
        args.hidden, args.envs, args.iterations, args.rounds
    );
    for p in &pairs {
        let f = |k: &str| p[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "  {} core(s), {} envs: in process {:.0} env steps/s, graph {:.0} → ratio {:.3} (goal ≥ 0.95); round trip p50 {:.1} µs, p99 {:.1} µs (goal p50 ≤ 20 µs)",
            p["sim_actors"],
            p["envs"],
            f("in_process_steps_per_s"),
            f("graph_steps_per_s"),
            f("graph_over_in_process"),
            f("rtt_p50_us"),
            f("rtt_p99_us")
        );
    }
    println!(
        "  bare ping-pong: p50 {floor50:.1} µs, p99 {floor99:.1} µs (iceoryx2 alone, the sides working {sim_us} / {learner_us} µs between messages)"
    );
    println!(
        "  1 → 2 sim actors (policy {:?}): {:.0} → {:.0} env steps/s collecting, {scaling:.2}× (goal ≥ 1.6×)",
        args.scaling_hidden, small1.collect_steps_per_s, small2.collect_steps_per_s
    );
    Ok(())
}
