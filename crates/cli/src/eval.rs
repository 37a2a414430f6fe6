//! `pedigree eval`: a checkpoint's terrain score d\* with its 95% interval,
//! by the ladder (default) or by a saturating curriculum run, for the policy
//! mean and for sampled actions.

use anyhow::{bail, Context, Result};
use pedigree_learn::checkpoint;
use pedigree_learn::ActorCritic;
use pedigree_proto::commands::{Actions, EvalArgs, Protocol};
use pedigree_proto::{EnvConfig, TerrainEval, TerrainGenome};
use pedigree_sim::ladder::{self, BatchPolicy, LadderPlan};
use pedigree_sim::score::ladder_score;
use pedigree_sim::{LadderScore, SaturateScore, VecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{Device, Kind, Tensor};

/// A loaded policy as the protocols' batch policy: the mean action, or a
/// sample from the Gaussian with its own seeded noise stream.
struct NetPolicy<'a> {
    net: &'a ActorCritic,
    noise: Option<ChaCha8Rng>,
    obs_dim: usize,
    action_dim: usize,
}

impl BatchPolicy for NetPolicy<'_> {
    fn act(&mut self, obs: &[f32], actions: &mut [f32]) {
        let k = (obs.len() / self.obs_dim) as i64;
        let dev = self.net.device();
        let eps = self.noise.as_mut().map(|rng| {
            let z: Vec<f32> = (0..actions.len())
                .map(|_| StandardNormal.sample(rng))
                .collect();
            Tensor::from_slice(&z)
                .view([k, self.action_dim as i64])
                .to_device(dev)
        });
        tch::no_grad(|| {
            let x = Tensor::from_slice(obs)
                .view([k, self.obs_dim as i64])
                .to_device(dev);
            let dist = self.net.label(&x);
            let a = match &eps {
                Some(e) => &dist.mean + &dist.std * e,
                None => dist.mean,
            };
            a.to_device(Device::Cpu)
                .to_kind(Kind::Float)
                .contiguous()
                .copy_data(actions, actions.len());
        });
    }
}

/// One terrain's results, per protocol and actions.
#[derive(serde::Serialize)]
struct TerrainReport {
    #[serde(flatten)]
    headline: TerrainEval,
    #[serde(skip_serializing_if = "Option::is_none")]
    ladder_mean: Option<LadderScore>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ladder_sampled: Option<LadderScore>,
    #[serde(skip_serializing_if = "Option::is_none")]
    saturate_mean: Option<SaturateScore>,
    #[serde(skip_serializing_if = "Option::is_none")]
    saturate_sampled: Option<SaturateScore>,
}

/// `pedigree eval`.
pub fn eval(args: &EvalArgs) -> Result<()> {
    let mut env_cfg = crate::load_config(args.env.as_ref())?;
    if !args.terrains.is_empty() {
        env_cfg.terrains = args.terrains.clone();
    } else if args.env.is_none() {
        bail!("give --terrains, or an --env file whose `terrains` to evaluate on");
    }
    let plan = checked_ladder_plan(args, &env_cfg)?;
    if args.protocol == Protocol::Saturate && (args.envs == 0 || args.patience == 0) {
        bail!("--envs and --patience must be at least 1");
    }
    if args.max_rounds == 0 {
        bail!("--max-rounds must be at least 1");
    }
    // Check the scoring config once, with the file named, before any work.
    for g in &env_cfg.terrains {
        ladder::scoring_config(&env_cfg, *g, 1, args.max_distance, args.seed)
            .validate()
            .map_err(|e| {
                e.in_file(
                    args.env
                        .as_deref()
                        .unwrap_or_else(|| std::path::Path::new("<eval>")),
                )
            })?;
    }
    let layout = VecEnv::layout_of(&env_cfg)?;
    let spec = pedigree_learn::EnvSpec::of_layout(&layout);
    let loaded = checkpoint::load(&args.checkpoint, &spec, Device::Cpu)
        .with_context(|| format!("checkpoint {}", args.checkpoint.display()))?;
    tch::set_num_threads(1);
    let modes: &[bool] = match args.actions {
        Actions::Both => &[false, true],
        Actions::Mean => &[false],
        Actions::Sampled => &[true],
    };
    let reports = score_terrains(args, &env_cfg, &plan, &loaded.policy, &spec, modes)?;
    if args.json {
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "checkpoint": loaded.path,
            "iteration": loaded.manifest.provenance.iteration,
            "protocol": args.protocol,
            "ladder": plan,
            "terrains": reports,
        }))?;
        match &args.out {
            Some(path) => checkpoint::write_atomic(path, text.as_bytes())?,
            None => println!("{text}"),
        }
        return Ok(());
    }
    print_table(args, &loaded, &plan, &reports);
    Ok(())
}

/// Scores `net` on every terrain of `env_cfg` with the protocol of `args`,
/// for each kind of actions in `modes` (`true` = sampled); the first mode
/// is the headline.
fn score_terrains(
    args: &EvalArgs,
    env_cfg: &EnvConfig,
    plan: &LadderPlan,
    net: &ActorCritic,
    spec: &pedigree_learn::EnvSpec,
    modes: &[bool],
) -> Result<Vec<TerrainReport>> {
    let mut reports = Vec::new();
    for (t, genome) in env_cfg.terrains.iter().enumerate() {
        let mut report = TerrainReport {
            headline: TerrainEval {
                terrain: genome.to_string(),
                score: pedigree_proto::ScoreInterval::exact(0.0),
                actions: String::new(),
                treats_per_episode: 0.0,
                mean_return: None,
                episodes: 0,
                sampled: None,
            },
            ladder_mean: None,
            ladder_sampled: None,
            saturate_mean: None,
            saturate_sampled: None,
        };
        for (m, &sampled) in modes.iter().enumerate() {
            // Every species meets the same envs; sampled actions get their
            // own noise stream.
            let seed = args.seed.wrapping_add(t as u64 * 7919);
            let mut policy = NetPolicy {
                net,
                noise: sampled.then(|| ChaCha8Rng::seed_from_u64(seed ^ 0x5a3d)),
                obs_dim: spec.obs_dim,
                action_dim: spec.action_dim,
            };
            let (score, treats, ret, episodes) = run_protocol(
                args,
                env_cfg,
                *genome,
                plan,
                seed,
                &mut policy,
                &mut report,
                sampled,
            )?;
            if m == 0 {
                report.headline.score = score;
                report.headline.actions = if sampled { "sampled" } else { "mean" }.into();
                report.headline.treats_per_episode = treats;
                report.headline.mean_return = ret;
                report.headline.episodes = episodes;
            } else {
                report.headline.sampled = Some(score);
            }
        }
        reports.push(report);
    }
    Ok(reports)
}

/// d\* of a checkpoint on `terrains` by the default ladder up to
/// `max_distance`, policy mean then sampled actions: what `pedigree bench
/// learn-curve` scores a run by.
pub fn ladder_of_checkpoint(
    checkpoint: &std::path::Path,
    env_cfg: &EnvConfig,
    seed: u64,
    max_distance: f32,
) -> Result<Vec<TerrainEval>> {
    let args = EvalArgs {
        seed,
        max_distance,
        ..EvalArgs::new(checkpoint)
    };
    let plan = checked_ladder_plan(&args, env_cfg)?;
    let layout = VecEnv::layout_of(env_cfg)?;
    let spec = pedigree_learn::EnvSpec::of_layout(&layout);
    let loaded = checkpoint::load(checkpoint, &spec, Device::Cpu)
        .with_context(|| format!("checkpoint {}", checkpoint.display()))?;
    Ok(
        score_terrains(&args, env_cfg, &plan, &loaded.policy, &spec, &[false, true])?
            .into_iter()
            .map(|r| r.headline)
            .collect(),
    )
}

/// [`ladder_plan`], refused with the flag at fault when the scoring map
/// cannot hold it or its rungs do not fit above the curriculum's d_min.
pub fn checked_ladder_plan(args: &EvalArgs, env_cfg: &EnvConfig) -> Result<LadderPlan> {
    if !(args.max_distance.is_finite() && args.max_distance <= 98.0) {
        bail!(
            "--max-distance {}: at most 98 m (the scoring map must hold it)",
            args.max_distance
        );
    }
    let plan = ladder_plan(args, env_cfg);
    plan.validate()
        .map_err(|e| anyhow::anyhow!("{e} (--max-distance and the env's task.curriculum.d_min)"))?;
    Ok(plan)
}

/// The ladder `args` ask for on `env_cfg`: from its curriculum's d_min
/// (at least 0.1 m) to `--max-distance`.
fn ladder_plan(args: &EvalArgs, env_cfg: &EnvConfig) -> LadderPlan {
    LadderPlan {
        min: env_cfg.task.curriculum.d_min.max(0.1),
        max: args.max_distance,
        rungs: args.rungs,
        envs_per_rung: args.envs_per_rung,
    }
}

/// Runs the chosen protocol for one terrain and one kind of actions, keeps
/// its details in `report`, and returns the score, treats per episode, mean
/// return and episodes.
#[allow(clippy::too_many_arguments)]
fn run_protocol(
    args: &EvalArgs,
    env_cfg: &EnvConfig,
    genome: TerrainGenome,
    plan: &LadderPlan,
    seed: u64,
    policy: &mut NetPolicy<'_>,
    report: &mut TerrainReport,
    sampled: bool,
) -> Result<(pedigree_proto::ScoreInterval, f64, Option<f64>, u64)> {
    match args.protocol {
        Protocol::Ladder => {
            let outcomes = ladder::run_ladder(env_cfg, genome, plan, seed, policy)?;
            let s = ladder_score(&outcomes, 1000, seed).expect("the plan has episodes");
            let out = (
                s.score,
                s.treats_per_episode,
                Some(s.mean_return),
                s.episodes as u64,
            );
            if sampled {
                report.ladder_sampled = Some(s);
            } else {
                report.ladder_mean = Some(s);
            }
            Ok(out)
        }
        Protocol::Saturate => {
            let s = ladder::run_saturate(
                env_cfg,
                genome,
                args.envs,
                args.max_distance,
                args.patience,
                args.max_rounds,
                seed,
                policy,
            )?;
            let out = (s.score, s.treats_per_episode, None, s.episodes);
            if sampled {
                report.saturate_sampled = Some(s);
            } else {
                report.saturate_mean = Some(s);
            }
            Ok(out)
        }
    }
}

fn print_table(
    args: &EvalArgs,
    loaded: &checkpoint::Loaded,
    plan: &LadderPlan,
    reports: &[TerrainReport],
) {
    match args.protocol {
        Protocol::Ladder => println!(
            "{} (iteration {}): ladder, {} rungs {:.1}–{:.1} m × {} envs, one episode each; d* = where P(fetch) crosses ½, 95% interval",
            loaded.path.display(),
            loaded.manifest.provenance.iteration,
            plan.rungs,
            plan.min,
            plan.max,
            plan.envs_per_rung
        ),
        Protocol::Saturate => println!(
            "{} (iteration {}): saturate, {} envs, curriculum up to {:.1} m until the median d stops rising ({} rounds)",
            loaded.path.display(),
            loaded.manifest.provenance.iteration,
            args.envs,
            args.max_distance,
            args.patience
        ),
    }
    println!(
        "{:<24} {:>8} {:<26} {:>10} {:>10} {:<26}",
        "terrain", "actions", "d* (m) [95%]", "treats/ep", "return", "sampled d* (m) [95%]"
    );
    for r in reports {
        let h = &r.headline;
        println!(
            "{:<24} {:>8} {:<26} {:>10.2} {:>10} {:<26}",
            h.terrain,
            h.actions,
            h.score.to_string(),
            h.treats_per_episode,
            h.mean_return
                .map_or_else(|| "–".to_string(), |x| format!("{x:.1}")),
            h.sampled.map_or_else(|| "–".to_string(), |s| s.to_string())
        );
        if let Some(l) = &r.ladder_mean {
            let curve: Vec<String> = l
                .curve
                .iter()
                .map(|p| format!("{:.1}:{}/{}", p.distance, p.successes, p.episodes))
                .collect();
            println!("    success by rung (mean): {}", curve.join(" "));
            println!("    episodes ended (mean): {}", l.ends);
        }
        if let Some(l) = &r.ladder_sampled {
            println!("    episodes ended (sampled): {}", l.ends);
        }
        if let Some(s) = &r.saturate_mean {
            let m: Vec<String> = s
                .median_by_round
                .iter()
                .map(|x| format!("{x:.1}"))
                .collect();
            println!("    median d by round (mean): {}", m.join(" "));
            println!("    episodes ended (mean): {}", s.ends);
        }
        if let Some(s) = &r.saturate_sampled {
            println!("    episodes ended (sampled): {}", s.ends);
        }
    }
}
