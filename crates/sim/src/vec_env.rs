//! `VecEnv`: B envs in worlds of `physics.pups_per_world` pups each, the
//! worlds stepped in turn on one thread or split over a few (each world is
//! independent, so results do not depend on the thread count).
//! Results go into slices the caller owns, so a sim actor can hand it
//! shared memory directly.

use std::sync::Arc;

use pedigree_proto::{EnvConfig, ObsLayout, TerrainGenome};
use rapier3d::prelude::PhysicsWorld;

use crate::env::{new_world, step_world, EnvSnapshot, EnvTerrain, PupEnv, StepInfo};
use crate::error::SimError;
use crate::robot::RobotModel;
use crate::terrain;

/// Where one `step` writes its results; each slice holds one entry per env
/// (`obs` holds `num_envs × obs_dim`, env-major).
pub struct StepBuffers<'a> {
    /// Observations after the step (after automatic resets).
    pub obs: &'a mut [f32],
    /// Each env's reward for the step.
    pub reward: &'a mut [f32],
    /// 1 where the episode terminated.
    pub terminated: &'a mut [u8],
    /// 1 where the episode hit its time limit.
    pub truncated: &'a mut [u8],
    /// Index of each env's terrain in the config's `terrains`.
    pub terrain_id: &'a mut [u32],
    /// Where wanted, the last observation of each episode that ended this
    /// step, before its automatic reset (`num_envs × obs_dim`; the rows of
    /// envs whose episode goes on are left as they were).
    pub final_obs: Option<&'a mut [f32]>,
}

/// Owned step outputs sized for one `VecEnv`, for callers that do not bring
/// their own memory (benchmarks, tools, tests).
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutputs {
    /// Observations, `num_envs × obs_dim`.
    pub obs: Vec<f32>,
    /// Each env's reward for the step.
    pub reward: Vec<f32>,
    /// 1 where the episode terminated.
    pub terminated: Vec<u8>,
    /// 1 where the episode hit its time limit.
    pub truncated: Vec<u8>,
    /// Terrain index per env.
    pub terrain_id: Vec<u32>,
}

impl StepOutputs {
    /// Zeroed outputs for `env`.
    pub fn for_env(env: &VecEnv) -> StepOutputs {
        let b = env.num_envs();
        StepOutputs {
            obs: vec![0.0; b * env.obs_dim()],
            reward: vec![0.0; b],
            terminated: vec![0; b],
            truncated: vec![0; b],
            terrain_id: vec![0; b],
        }
    }

    /// Borrows them as the slices `VecEnv::step` writes into.
    pub fn buffers(&mut self) -> StepBuffers<'_> {
        StepBuffers {
            obs: &mut self.obs,
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            terrain_id: &mut self.terrain_id,
            final_obs: None,
        }
    }
}

/// Totals over the envs of one `step`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepSummary {
    /// Treats fetched.
    pub fetches: u32,
    /// Episodes ended (terminated or truncated).
    pub episodes_ended: u32,
    /// Envs reset because their state went non-finite.
    pub nan_resets: u32,
    /// The episodes that ended, by cause.
    pub ends: pedigree_proto::EpisodeEnds,
}

impl StepSummary {
    /// Adds `other`'s counts to these.
    pub fn add(&mut self, other: &StepSummary) {
        self.fetches += other.fetches;
        self.episodes_ended += other.episodes_ended;
        self.nan_resets += other.nan_resets;
        self.ends.add(&other.ends);
    }
}

/// Curriculum standing of the envs on one terrain.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TerrainScore {
    /// The terrain.
    pub genome: TerrainGenome,
    /// Envs on it.
    pub envs: usize,
    /// Median curriculum distance `d` over those envs, m: the terrain score
    /// once `d` has saturated.
    pub median_distance: f32,
    /// Mean `d`, m.
    pub mean_distance: f32,
    /// Treats fetched per finished episode, averaged over all episodes so far.
    pub fetches_per_episode: f32,
    /// Episodes finished.
    pub episodes: u64,
    /// Mean difficulty of the terrain those envs train on now: the
    /// genome's own, or lower under `task.terrain_levels`.
    pub mean_difficulty: f32,
}

/// A batch of pup envs.
pub struct VecEnv {
    /// Env `i` lives in `worlds[i / per_world]`.
    pub(crate) envs: Vec<PupEnv>,
    pub(crate) worlds: Vec<PhysicsWorld>,
    per_world: usize,
    seeds: Vec<u64>,
    threads: usize,
    cfg: Arc<EnvConfig>,
    model: Arc<RobotModel>,
    layout: ObsLayout,
}

/// SplitMix64: decorrelates the per-env seeds derived from one base seed.
fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

impl VecEnv {
    /// Validates `cfg`, loads the robot, generates each terrain once and
    /// builds `cfg.num_envs` envs, terrains assigned round-robin.
    pub fn new(cfg: EnvConfig) -> Result<VecEnv, SimError> {
        cfg.validate().map_err(|e| e.in_file("<config>"))?;
        let model = Arc::new(RobotModel::load(&cfg.robot, cfg.physics.friction)?);
        VecEnv::with_model(cfg, model)
    }

    /// The observation layout the envs of `cfg` have, without building any
    /// (the robot is loaded for its joint count): what a learner declares to
    /// the sim actors of its job.
    pub fn layout_of(cfg: &EnvConfig) -> Result<ObsLayout, SimError> {
        cfg.validate().map_err(|e| e.in_file("<config>"))?;
        let model = RobotModel::load(&cfg.robot, cfg.physics.friction)?;
        Ok(cfg.obs_layout(&model.joint_names()))
    }

    /// As [`VecEnv::new`] with an already loaded robot.
    /// `[physics] pgs_iterations = "auto"` is chosen here for the robot
    /// ([`crate::solver::resolve`]); [`VecEnv::config`] has the count.
    pub fn with_model(cfg: EnvConfig, model: Arc<RobotModel>) -> Result<VecEnv, SimError> {
        let (cfg, _) = crate::solver::resolve(&cfg)?;
        let cfg = Arc::new(cfg);
        let terrain_levels = &cfg.task.terrain_levels;
        let terrains: Vec<EnvTerrain> = cfg
            .terrains
            .iter()
            .enumerate()
            .map(|(id, g)| EnvTerrain {
                genome: *g,
                id: id as u32,
                levels: terrain_levels
                    .level_genomes(g)
                    .iter()
                    .map(|l| Arc::new(terrain::generate(l, &cfg.map)))
                    .collect(),
            })
            .collect();
        let seeds: Vec<u64> = (0..cfg.num_envs)
            .map(|i| splitmix64(cfg.seed ^ splitmix64(i as u64)))
            .collect();
        // A count that does not divide the envs leaves the last world
        // fuller ones' remainder (configs are refused such a count; a sim
        // actor given a share of a job's envs may meet one).
        let per_world = (cfg.physics.pups_per_world as usize).clamp(1, cfg.num_envs.max(1));
        let mut envs = Vec::with_capacity(cfg.num_envs);
        let mut worlds = Vec::new();
        for first in (0..cfg.num_envs).step_by(per_world) {
            let mut world = new_world(&cfg);
            let count = per_world.min(cfg.num_envs - first);
            for (slot, i) in (first..first + count).enumerate() {
                let t = i % terrains.len();
                let level = terrain_levels.initial_level(seeds[i]);
                envs.push(PupEnv::new_in(
                    &mut world,
                    slot,
                    count == 1,
                    cfg.clone(),
                    model.clone(),
                    terrains[t].clone(),
                    level,
                    seeds[i],
                ));
            }
            worlds.push(world);
        }
        let layout = cfg.obs_layout(&model.joint_names());
        Ok(VecEnv {
            envs,
            worlds,
            per_world,
            seeds,
            threads: 1,
            cfg,
            model,
            layout,
        })
    }

    /// Number of envs B.
    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Observation size per env.
    pub fn obs_dim(&self) -> usize {
        self.layout.obs_dim()
    }

    /// Action size per env.
    pub fn action_dim(&self) -> usize {
        self.layout.action_dim()
    }

    /// The observation layout (its `hash()` is what processes compare).
    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    /// The config in use.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// The robot model.
    pub fn robot(&self) -> &RobotModel {
        &self.model
    }

    /// The envs.
    pub fn envs(&self) -> &[PupEnv] {
        &self.envs
    }

    /// The world env `i` lives in (for viewers and tests).
    pub fn world_of(&self, i: usize) -> &PhysicsWorld {
        &self.worlds[i / self.per_world]
    }

    /// Pups per world.
    pub fn pups_per_world(&self) -> usize {
        self.per_world
    }

    /// Mutable access to one env and its world (tests and viewers).
    pub fn env_mut(&mut self, i: usize) -> EnvMut<'_> {
        EnvMut {
            env: &mut self.envs[i],
            world: &mut self.worlds[i / self.per_world],
        }
    }

    /// Writes the current observations (e.g. the first ones, before any step).
    pub fn observe(&self, obs: &mut [f32]) -> Result<(), SimError> {
        let d = self.obs_dim();
        check("obs", obs.len(), self.num_envs() * d)?;
        for (env, o) in self.envs.iter().zip(obs.chunks_exact_mut(d)) {
            env.write_obs(o);
        }
        Ok(())
    }

    /// Steps envs on up to `threads` threads (1 = the caller's thread only).
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// The envs as [`VecEnv::new`] builds them with base seed `seed` (the
    /// robot and terrains kept, curricula back at `d_init`).
    pub fn reseed(&mut self, seed: u64) -> Result<(), SimError> {
        let mut cfg = (*self.cfg).clone();
        cfg.seed = seed;
        let threads = self.threads;
        *self = VecEnv::with_model(cfg, self.model.clone())?;
        self.threads = threads;
        Ok(())
    }

    /// Restarts every env (see [`PupEnv::restarted_in`]) with a seed
    /// derived from its own and `epoch`, each world made anew with its
    /// pups in the same order.
    pub fn restart(&mut self, epoch: u64) {
        let per = self.per_world;
        for (w, (world, envs)) in self
            .worlds
            .iter_mut()
            .zip(self.envs.chunks_mut(per))
            .enumerate()
        {
            let mut fresh = new_world(&self.cfg);
            let alone = envs.len() == 1;
            for (slot, env) in envs.iter_mut().enumerate() {
                let seed = self.seeds[w * per + slot];
                *env = env.restarted_in(
                    &mut fresh,
                    slot,
                    alone,
                    splitmix64(seed ^ splitmix64(epoch.wrapping_add(0x5eed))),
                );
            }
            *world = fresh;
        }
    }

    /// Every env's [`EnvSnapshot`], in env order.
    pub fn snapshot(&self) -> Vec<EnvSnapshot> {
        self.envs.iter().map(PupEnv::snapshot).collect()
    }

    /// Restores [`VecEnv::snapshot`]; the count must match.
    pub fn restore(&mut self, snapshots: &[EnvSnapshot]) -> Result<(), SimError> {
        check("snapshots", snapshots.len(), self.num_envs())?;
        let per = self.per_world;
        for (i, (env, s)) in self.envs.iter_mut().zip(snapshots).enumerate() {
            env.restore(&mut self.worlds[i / per], s);
        }
        Ok(())
    }

    /// Steps every env with its slice of `actions` (`num_envs × action_dim`).
    pub fn step(&mut self, actions: &[f32], out: StepBuffers<'_>) -> Result<StepSummary, SimError> {
        let (b, d, a) = (self.num_envs(), self.obs_dim(), self.action_dim());
        check("actions", actions.len(), b * a)?;
        check("obs", out.obs.len(), b * d)?;
        check("reward", out.reward.len(), b)?;
        check("terminated", out.terminated.len(), b)?;
        check("truncated", out.truncated.len(), b)?;
        check("terrain_id", out.terrain_id.len(), b)?;
        if let Some(f) = &out.final_obs {
            check("final_obs", f.len(), b * d)?;
        }
        let (pw, nw) = (self.per_world, self.worlds.len());
        let threads = self.threads.min(nw).max(1);
        if threads == 1 {
            return Ok(step_chunk(
                &mut self.worlds,
                &mut self.envs,
                pw,
                actions,
                out,
                d,
                a,
            ));
        }
        // Worlds differ in cost (a pup lying on the ground has more
        // contacts than one standing), so a fixed share per thread would
        // wait for the slowest share; but a world that moves between
        // threads from step to step is pulled from the other core's cache.
        // So each thread has a home run of worlds, the same at every step,
        // which it steps from the front, and a thread done with its own
        // takes worlds from the back of the others'. Which thread steps a
        // world does not change it.
        let mut homes: Vec<std::sync::Mutex<std::collections::VecDeque<_>>> = Vec::new();
        let per_thread = nw.div_ceil(threads);
        let mut rest = Some(out);
        let mut worlds = self.worlds.as_mut_slice();
        let mut envs = self.envs.as_mut_slice();
        let mut acts = actions;
        for _ in 0..threads {
            let mut home = std::collections::VecDeque::new();
            for _ in 0..per_thread.min(worlds.len()) {
                let n = pw.min(envs.len());
                let (w, w_rest) = worlds.split_at_mut(1);
                let (e, e_rest) = envs.split_at_mut(n);
                let (x, x_rest) = acts.split_at(n * a);
                let (o, o_rest) = rest.take().expect("buffers left").split(n, d);
                home.push_back((w, e, x, o));
                worlds = w_rest;
                envs = e_rest;
                acts = x_rest;
                rest = Some(o_rest);
            }
            homes.push(std::sync::Mutex::new(home));
        }
        let homes = &homes;
        let work = |me: usize| {
            let mut total = StepSummary::default();
            loop {
                // Taken in its own statement, so the lock is let go before
                // the world is stepped.
                let own = homes[me]
                    .lock()
                    .expect("no thread panics holding it")
                    .pop_front();
                let piece = own.or_else(|| {
                    (1..threads).find_map(|k| {
                        homes[(me + k) % threads]
                            .lock()
                            .expect("no thread panics holding it")
                            .pop_back()
                    })
                });
                let Some((w, e, x, o)) = piece else {
                    return total;
                };
                total.add(&step_chunk(w, e, pw, x, o, d, a));
            }
        };
        Ok(std::thread::scope(|scope| {
            let helpers: Vec<_> = (1..threads).map(|t| scope.spawn(move || work(t))).collect();
            let mut total = work(0);
            for h in helpers {
                total.add(&h.join().expect("an env thread panicked"));
            }
            total
        }))
    }

    /// Curriculum standing per terrain, in the order of the config's `terrains`.
    pub fn terrain_scores(&self) -> Vec<TerrainScore> {
        self.cfg
            .terrains
            .iter()
            .enumerate()
            .map(|(t, genome)| {
                let on: Vec<&PupEnv> = self
                    .envs
                    .iter()
                    .filter(|e| e.terrain_id() as usize == t)
                    .collect();
                let mut d: Vec<f32> = on.iter().map(|e| e.curriculum().distance()).collect();
                let median = crate::score::median_f32(&mut d);
                let episodes: u64 = on.iter().map(|e| e.stats().episodes).sum();
                let fetches: u64 = on.iter().map(|e| e.stats().fetches).sum();
                TerrainScore {
                    genome: *genome,
                    envs: on.len(),
                    median_distance: median,
                    mean_distance: d.iter().sum::<f32>() / d.len().max(1) as f32,
                    fetches_per_episode: if episodes == 0 {
                        0.0
                    } else {
                        fetches as f32 / episodes as f32
                    },
                    episodes,
                    mean_difficulty: on.iter().map(|e| e.level_difficulty()).sum::<f32>()
                        / on.len().max(1) as f32,
                }
            })
            .collect()
    }
}

/// Steps `worlds` in turn, each with its `per_world` envs of `envs`,
/// writing into `out` (sized for exactly these envs).
fn step_chunk(
    worlds: &mut [PhysicsWorld],
    envs: &mut [PupEnv],
    per_world: usize,
    actions: &[f32],
    out: StepBuffers<'_>,
    d: usize,
    a: usize,
) -> StepSummary {
    let mut summary = StepSummary::default();
    let mut final_obs = out.final_obs;
    let mut infos = vec![StepInfo::default(); envs.len()];
    for (w, (world, pups)) in worlds
        .iter_mut()
        .zip(envs.chunks_mut(per_world))
        .enumerate()
    {
        let first = w * per_world;
        let (env_rows, obs_rows) = (
            first..first + pups.len(),
            first * d..(first + pups.len()) * d,
        );
        step_world(
            world,
            pups,
            &actions[env_rows.start * a..env_rows.end * a],
            &mut out.obs[obs_rows.clone()],
            final_obs.as_deref_mut().map(|f| &mut f[obs_rows]),
            &mut infos[env_rows],
        );
    }
    for (i, (env, info)) in envs.iter().zip(&infos).enumerate() {
        out.reward[i] = info.reward;
        out.terminated[i] = info.terminated() as u8;
        out.truncated[i] = info.truncated() as u8;
        out.terrain_id[i] = env.terrain_id();
        summary.fetches += info.fetched as u32;
        summary.episodes_ended += info.end.is_some() as u32;
        summary.nan_resets += info.nan_reset() as u32;
        if let Some(end) = info.end {
            summary.ends.count(end);
        }
    }
    summary
}

impl<'a> StepBuffers<'a> {
    /// Splits off the first `n` envs' buffers.
    fn split(self, n: usize, d: usize) -> (StepBuffers<'a>, StepBuffers<'a>) {
        let (o1, o2) = self.obs.split_at_mut(n * d);
        let (r1, r2) = self.reward.split_at_mut(n);
        let (d1, d2) = self.terminated.split_at_mut(n);
        let (t1, t2) = self.truncated.split_at_mut(n);
        let (i1, i2) = self.terrain_id.split_at_mut(n);
        let (f1, f2) = match self.final_obs {
            Some(f) => {
                let (f1, f2) = f.split_at_mut(n * d);
                (Some(f1), Some(f2))
            }
            None => (None, None),
        };
        (
            StepBuffers {
                obs: o1,
                reward: r1,
                terminated: d1,
                truncated: t1,
                terrain_id: i1,
                final_obs: f1,
            },
            StepBuffers {
                obs: o2,
                reward: r2,
                terminated: d2,
                truncated: t2,
                terrain_id: i2,
                final_obs: f2,
            },
        )
    }
}

fn check(name: &'static str, got: usize, expected: usize) -> Result<(), SimError> {
    if got == expected {
        Ok(())
    } else {
        Err(SimError::Buffer {
            name,
            got,
            expected,
        })
    }
}

/// One env of a [`VecEnv`] and the world it lives in.
pub struct EnvMut<'a> {
    env: &'a mut PupEnv,
    world: &'a mut PhysicsWorld,
}

impl EnvMut<'_> {
    /// [`PupEnv::step`] in its world (a pup alone in it only).
    pub fn step(&mut self, action: &[f32], obs: &mut [f32]) -> StepInfo {
        self.env.step(self.world, action, obs)
    }

    /// [`PupEnv::step_keeping_final`] in its world (a pup alone in it only).
    pub fn step_keeping_final(
        &mut self,
        action: &[f32],
        obs: &mut [f32],
        final_obs: Option<&mut [f32]>,
    ) -> StepInfo {
        self.env
            .step_keeping_final(self.world, action, obs, final_obs)
    }

    /// [`PupEnv::place_base`].
    pub fn place_base(&mut self, x: f32, y: f32) {
        self.env.place_base(self.world, x, y);
    }

    /// [`PupEnv::set_base_velocity`].
    pub fn set_base_velocity(&mut self, v: [f32; 3]) {
        self.env.set_base_velocity(self.world, v);
    }

    /// [`PupEnv::restore`].
    pub fn restore(&mut self, s: &EnvSnapshot) {
        self.env.restore(self.world, s);
    }

    /// [`PupEnv::reset`].
    pub fn reset(&mut self) {
        self.env.reset(self.world);
    }

    /// The world it lives in.
    pub fn world(&self) -> &PhysicsWorld {
        self.world
    }

    /// [`PupEnv::link_poses`] in its world.
    pub fn link_poses(&self) -> Vec<[f32; 7]> {
        self.env.link_poses(self.world)
    }

    /// [`PupEnv::link_contacts`] in its world.
    pub fn link_contacts(&self) -> Vec<usize> {
        self.env.link_contacts(self.world)
    }
}

impl std::ops::Deref for EnvMut<'_> {
    type Target = PupEnv;
    fn deref(&self) -> &PupEnv {
        self.env
    }
}
