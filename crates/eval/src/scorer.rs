//! `pedigree eval`'s scorer: a checkpoint's policy run on every terrain of
//! an env config by the ladder (default) or the saturating curriculum,
//! with the policy mean and with sampled actions, into the rows of an
//! [`pedigree_proto::eval::EvalReport`].

use anyhow::{bail, Context, Result};
use pedigree_learn::actor::PolicyActor;
use pedigree_learn::checkpoint;
use pedigree_learn::ActorCritic;
use pedigree_proto::commands::{EvalArgs, Protocol};
use pedigree_proto::eval::{LadderPlan, TerrainReport};
use pedigree_proto::{EnvConfig, TerrainEval, TerrainGenome};
use pedigree_sim::ladder::{self, BatchPolicy};
use pedigree_sim::score::ladder_score;
use pedigree_sim::VecEnv;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::Device;

/// Scores `net` on every terrain of `env_cfg` with the protocol of `args`,
/// for each kind of actions in `modes` (`true` = sampled); the first mode
/// is the headline.
pub fn score_terrains(
    args: &EvalArgs,
    env_cfg: &EnvConfig,
    plan: &LadderPlan,
    net: &ActorCritic,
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
            let mut actor = if sampled {
                PolicyActor::sampled(net, ChaCha8Rng::seed_from_u64(seed ^ 0x5a3d))
            } else {
                PolicyActor::mean(net)
            };
            let mut policy = |obs: &[f32], actions: &mut [f32]| actor.act(obs, actions);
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
        score_terrains(&args, env_cfg, &plan, &loaded.policy, &[false, true])?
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
    policy: &mut dyn BatchPolicy,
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
