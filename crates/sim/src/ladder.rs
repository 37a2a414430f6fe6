//! The two scoring protocols on real envs. A policy comes in as a function
//! from a batch of observations to actions, so this module knows nothing of
//! networks.
//!
//! * **Ladder** (the default): one episode per env, each env's first treat at
//!   a fixed distance (a rung); several envs per rung, with their own seeds
//!   and headings. [`crate::score::ladder_score`] turns the outcomes into d\*.
//! * **Saturate** (the check): PG-1's own procedure, the eq.-1 curriculum run
//!   from `d_init` until the median `d` has stopped rising.

use pedigree_proto::eval::{LadderPlan, SaturateScore};
use pedigree_proto::{EnvConfig, EpisodeEnds, TerrainGenome};

use crate::env::{EnvSnapshot, EnvStats};
use crate::error::SimError;
use crate::score::{median_with_interval, EpisodeOutcome};
use crate::vec_env::VecEnv;

/// A batch policy: observations `[k, obs_dim]` of the envs still running to
/// actions `[k, action_dim]`.
pub trait BatchPolicy {
    /// Writes the actions for `obs` into `actions`.
    fn act(&mut self, obs: &[f32], actions: &mut [f32]);
}

impl<F: FnMut(&[f32], &mut [f32])> BatchPolicy for F {
    fn act(&mut self, obs: &[f32], actions: &mut [f32]) {
        self(obs, actions)
    }
}

/// The env config that scores one terrain: `envs` envs of `genome`, seeded
/// by `seed`, with the curriculum's ceiling raised to `d_max`, the map
/// grown to hold treats that far (a bigger map of the same genome), and no
/// terrain levels: a score is always on the terrain as given.
pub fn scoring_config(
    base: &EnvConfig,
    genome: TerrainGenome,
    envs: usize,
    d_max: f32,
    seed: u64,
) -> EnvConfig {
    let mut cfg = base.clone();
    cfg.terrains = vec![genome];
    cfg.num_envs = envs;
    // The ladder steps each env on its own (their episodes end apart).
    cfg.physics.pups_per_world = 1;
    cfg.seed = seed;
    cfg.task.terrain_levels = Default::default();
    let c = &mut cfg.task.curriculum;
    c.d_max = c.d_max.max(d_max);
    c.d_min = c.d_min.min(d_max);
    c.d_init = c.d_init.clamp(c.d_min, c.d_max);
    let needed = 2.0 * (c.d_max + 2.0);
    cfg.map.size = cfg.map.size.max(needed.ceil());
    cfg
}

/// Runs one episode in every env of `env`, env `i` starting with its first
/// treat `distances[i]` away, and returns what each did. Envs that end
/// their episode stop; the policy sees only the envs still running.
pub fn run_episodes(
    env: &mut VecEnv,
    distances: &[f32],
    policy: &mut dyn BatchPolicy,
) -> Result<Vec<EpisodeOutcome>, SimError> {
    let n = env.num_envs();
    if distances.len() != n {
        return Err(SimError::Buffer {
            name: "distances",
            got: distances.len(),
            expected: n,
        });
    }
    let (d, a) = (env.obs_dim(), env.action_dim());
    for (i, &r) in distances.iter().enumerate() {
        let mut e = env.env_mut(i);
        e.restore(&EnvSnapshot {
            distance: r,
            stats: EnvStats::default(),
            level: 0,
        });
        e.reset();
        if (e.curriculum().distance() - r).abs() > 1e-6 {
            return Err(SimError::Scoring(format!(
                "a rung at {r} m is outside the curriculum's [d_min, d_max]"
            )));
        }
    }
    let mut outcomes: Vec<EpisodeOutcome> = distances
        .iter()
        .map(|&distance| EpisodeOutcome {
            distance,
            fetches: 0,
            episode_return: 0.0,
            steps: 0,
            end: None,
        })
        .collect();
    let mut active: Vec<usize> = (0..n).collect();
    // Observations of the running envs, packed in `active` order. Each step
    // writes an env's next observation straight into its packed slot of the
    // next round, so no observation is computed twice.
    let mut obs = vec![0.0f32; n * d];
    let mut next = vec![0.0f32; n * d];
    let mut actions = vec![0.0f32; n * a];
    for (j, &i) in active.iter().enumerate() {
        env.envs()[i].write_obs(&mut obs[j * d..(j + 1) * d]);
    }
    while !active.is_empty() {
        let k = active.len();
        policy.act(&obs[..k * d], &mut actions[..k * a]);
        let mut still = Vec::with_capacity(k);
        for (j, &i) in active.iter().enumerate() {
            // An env that ends here leaves its slot to the next one that runs on.
            let slot = still.len();
            let info = env.env_mut(i).step(
                &actions[j * a..(j + 1) * a],
                &mut next[slot * d..(slot + 1) * d],
            );
            let o = &mut outcomes[i];
            o.steps += 1;
            o.fetches += info.fetched as u32;
            o.episode_return += info.reward;
            if info.end.is_some() {
                o.end = info.end;
            } else {
                still.push(i);
            }
        }
        std::mem::swap(&mut obs, &mut next);
        active = still;
    }
    Ok(outcomes)
}

/// The ladder: `plan.envs_per_rung` envs on each rung of `genome`, one
/// episode each.
pub fn run_ladder(
    base: &EnvConfig,
    genome: TerrainGenome,
    plan: &LadderPlan,
    seed: u64,
    policy: &mut dyn BatchPolicy,
) -> Result<Vec<EpisodeOutcome>, SimError> {
    plan.validate().map_err(SimError::Scoring)?;
    let rungs = plan.distances();
    let distances: Vec<f32> = rungs
        .iter()
        .flat_map(|&r| std::iter::repeat_n(r, plan.envs_per_rung))
        .collect();
    let mut cfg = scoring_config(base, genome, distances.len(), plan.max, seed);
    cfg.task.curriculum.d_min = cfg.task.curriculum.d_min.min(plan.min);
    let mut env = VecEnv::new(cfg)?;
    run_episodes(&mut env, &distances, policy)
}

/// PG-1's procedure: `envs` envs of `genome` run the eq.-1 curriculum from
/// `d_init` (ceiling `d_max`), one round being one episode length of steps,
/// until the median `d` has not reached a new high for `patience` rounds
/// (or `max_rounds` have run).
#[allow(clippy::too_many_arguments)]
pub fn run_saturate(
    base: &EnvConfig,
    genome: TerrainGenome,
    envs: usize,
    d_max: f32,
    patience: usize,
    max_rounds: usize,
    seed: u64,
    policy: &mut dyn BatchPolicy,
) -> Result<SaturateScore, SimError> {
    if envs == 0 || patience == 0 || max_rounds == 0 {
        return Err(SimError::Scoring(
            "saturate needs at least 1 env, 1 round of patience and 1 round".into(),
        ));
    }
    let cfg = scoring_config(base, genome, envs, d_max, seed);
    let steps_per_round = cfg.episode_steps() as usize;
    let mut env = VecEnv::new(cfg)?;
    let (d, a) = (env.obs_dim(), env.action_dim());
    let mut obs = vec![0.0f32; envs * d];
    let mut actions = vec![0.0f32; envs * a];
    let mut out = crate::vec_env::StepOutputs::for_env(&env);
    env.observe(&mut obs)?;
    let mut history: Vec<Vec<f64>> = Vec::new();
    let mut median_by_round = Vec::new();
    let (mut best, mut since_best) = (f64::NEG_INFINITY, 0);
    let mut ends = EpisodeEnds::default();
    for _ in 0..max_rounds {
        for _ in 0..steps_per_round {
            policy.act(&obs, &mut actions);
            ends.add(&env.step(&actions, out.buffers())?.ends);
            obs.copy_from_slice(&out.obs);
        }
        let ds: Vec<f64> = env
            .envs()
            .iter()
            .map(|e| e.curriculum().distance() as f64)
            .collect();
        let mut sorted = ds.clone();
        sorted.sort_by(f64::total_cmp);
        let median = crate::score::quantile(&sorted, 0.5);
        median_by_round.push(median);
        history.push(ds);
        if median > best {
            best = median;
            since_best = 0;
        } else {
            since_best += 1;
            if since_best >= patience {
                break;
            }
        }
    }
    let tail = &history[history.len().saturating_sub(patience)..];
    let per_env: Vec<f64> = (0..envs)
        .map(|i| tail.iter().map(|r| r[i]).sum::<f64>() / tail.len() as f64)
        .collect();
    let score = median_with_interval(&per_env, 1000, seed).expect("at least one env");
    let episodes: u64 = env.envs().iter().map(|e| e.stats().episodes).sum();
    let fetches: u64 = env.envs().iter().map(|e| e.stats().fetches).sum();
    Ok(SaturateScore {
        score,
        median_by_round,
        treats_per_episode: fetches as f64 / episodes.max(1) as f64,
        episodes,
        ends,
    })
}
