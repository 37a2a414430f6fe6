//! One pup: PD control, observation, reward, termination and the treat
//! curriculum. A pup lives in a rapier world that it may share with other
//! pups (`physics.pups_per_world`): the world is not its own, so every
//! method that touches physics takes it, and stepping is split into the
//! phases a shared world needs (before physics, around each physics step,
//! after physics; see [`step_world`]).

use std::sync::Arc;

pub use pedigree_proto::episode::{EpisodeEnd, EpisodeEnds};
use pedigree_proto::obs::scales;
use pedigree_proto::{EnvConfig, ObsLayout, PdLaw, TerrainGenome};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use crate::curriculum::Curriculum;
use crate::robot::{slot_groups, RobotHandles, RobotModel};
use crate::terrain::HeightMap;

/// Reward terms of the last step, each already weighted (their sum is the
/// reward).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RewardTerms {
    /// Fetch bonus.
    pub fetch: f32,
    /// Progress toward the treat.
    pub progress: f32,
    /// Alive bonus.
    pub alive: f32,
    /// Torque penalty (≤ 0).
    pub torque: f32,
    /// Action-rate penalty (≤ 0).
    pub action_rate: f32,
    /// Orientation penalty (≤ 0).
    pub orientation: f32,
    /// Termination penalty (≤ 0).
    pub termination: f32,
    /// Penalty for `robot.penalised` links on the ground (≤ 0).
    pub link_contact: f32,
    /// Feet air time: on each touchdown, the swing's length beyond
    /// [`FEET_AIR_TIME_TARGET_S`] (negative for shorter swings).
    pub feet_air_time: f32,
}

impl RewardTerms {
    /// The reward: the sum of the terms.
    pub fn total(&self) -> f32 {
        self.fetch
            + self.progress
            + self.alive
            + self.torque
            + self.action_rate
            + self.orientation
            + self.termination
            + self.link_contact
            + self.feet_air_time
    }
}

/// The swing a foot's touchdown is rewarded against by
/// `task.reward.feet_air_time`, s: legged_gym's 0.5 s, used there for
/// ANYmal and the A1 alike.
pub const FEET_AIR_TIME_TARGET_S: f32 = 0.5;

/// What one policy step of one env produced besides its observation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepInfo {
    /// The reward.
    pub reward: f32,
    /// The episode terminated (fall, base contact, a knee down, off the
    /// map, non-finite state).
    pub done: bool,
    /// The episode hit its time limit (not a termination).
    pub truncated: bool,
    /// A treat was fetched this step.
    pub fetched: bool,
    /// The state went non-finite; the env was reset.
    pub nan_reset: bool,
    /// The episode ended because this link's frame (a knee: neither the
    /// base nor a foot; model order) came within `task.min_link_height` of
    /// the ground.
    pub knelt: Option<usize>,
    /// Why the episode ended, on the step that ended it (`done` or
    /// `truncated`).
    pub end: Option<EpisodeEnd>,
    /// The weighted reward terms.
    pub terms: RewardTerms,
}

/// Counters kept over the env's life.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvStats {
    /// Episodes finished.
    pub episodes: u64,
    /// Treats fetched.
    pub fetches: u64,
    /// Resets caused by a non-finite state.
    pub nan_resets: u64,
    /// Treats fetched in the last finished episode.
    pub last_episode_fetches: u32,
    /// Why the last finished episode ended (none before the first).
    #[serde(default)]
    pub last_episode_end: Option<EpisodeEnd>,
}

/// The part of an env that outlives episodes (see [`PupEnv::snapshot`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvSnapshot {
    /// Curriculum distance `d`.
    pub distance: f32,
    /// Its episode counters (resets, fetches, ends by cause).
    pub stats: EnvStats,
    /// Terrain level (`task.terrain_levels`; 0 when it is off). Checkpoints
    /// written before levels existed have none and read as 0.
    #[serde(default)]
    pub level: u32,
}

/// The terrain an env lives on: the genome it was given and one map per
/// level of `task.terrain_levels`.
#[derive(Debug, Clone)]
pub struct EnvTerrain {
    /// The genome as configured: what the env is reported and scored under.
    pub genome: TerrainGenome,
    /// Its index in the config's `terrains`.
    pub id: u32,
    /// One map per level, easiest first; a single one, of `genome` itself,
    /// when the terrain curriculum is off.
    pub levels: Arc<[Arc<HeightMap>]>,
}

/// The physical state read back after a step.
#[derive(Debug, Clone, Default)]
struct State {
    pos: Vector,
    rot: Rotation,
    linvel: Vector,
    angvel: Vector,
    q: Vec<f32>,
    qd: Vec<f32>,
}

impl State {
    fn is_finite(&self) -> bool {
        self.pos.is_finite()
            && self.rot.is_finite()
            && self.linvel.is_finite()
            && self.angvel.is_finite()
            && self.q.iter().chain(&self.qd).all(|v| v.is_finite())
    }
}

/// A rapier world set up for `cfg`'s physics, empty.
pub fn new_world(cfg: &EnvConfig) -> PhysicsWorld {
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0, -9.81);
    world.integration_parameters.dt = cfg.physics.dt;
    world.integration_parameters.num_solver_iterations = cfg.physics.solver_iterations as usize;
    world.integration_parameters.num_internal_pgs_iterations =
        cfg.physics.pgs_iterations.count() as usize;
    world
}

/// One env: its terrain, robot and curriculum, in a world it may share
/// with other pups (in `slot` of it).
pub struct PupEnv {
    /// Its place among the pups of its world (which collision groups it
    /// has).
    slot: usize,
    /// Whether it is alone in its world (then a new level gets it a fresh
    /// world, as before worlds were shared).
    alone: bool,
    ground: RigidBodyHandle,
    robot: RobotHandles,
    terrain_collider: ColliderHandle,
    terrain: EnvTerrain,
    /// The level this env trains on now, and its map.
    level: usize,
    map: Arc<HeightMap>,
    model: Arc<RobotModel>,
    cfg: Arc<EnvConfig>,
    layout: ObsLayout,
    rng: ChaCha8Rng,
    curriculum: Curriculum,
    treat: [f32; 2],
    prev_dist: f32,
    step_in_episode: u32,
    episode_steps: u32,
    last_action: Vec<f32>,
    targets: Vec<f32>,
    /// Each motor's torque bound this step (its effort, or 0 past its
    /// velocity limit when the PD torque would speed it up).
    max_torques: Vec<f32>,
    /// The torques the explicit PD law applied at the last physics step
    /// (N·m; zeros under the implicit law, whose torques rapier keeps).
    torques: Vec<f32>,
    /// `robot.enforce_velocity_limits`, and some joint has a limit.
    velocity_limited: bool,
    state: State,
    stats: EnvStats,
    cos_max_tilt: f32,
    /// Bodies (model order) whose frame must stay `task.min_link_height`
    /// above the ground.
    kneeling_links: Vec<usize>,
    /// `robot.penalised` links, when their contact costs anything.
    penalised_links: Vec<usize>,
    /// The feet (model order), when their air time is rewarded.
    air_timed_feet: Vec<usize>,
    /// Each of `air_timed_feet`: seconds since it last touched the ground,
    /// and whether it touched it at the end of the last step.
    feet_air_s: Vec<f32>,
    feet_were_down: Vec<bool>,
}

impl PupEnv {
    /// Builds an env on `terrain` at `level` (clamped to its levels),
    /// seeded with `seed`, in `slot` of `world` (a world of
    /// [`new_world`]; slots below [`pedigree_proto::config::MAX_PUPS_PER_WORLD`],
    /// each used once); `alone` when it is the world's only pup.
    #[allow(clippy::too_many_arguments)]
    pub fn new_in(
        world: &mut PhysicsWorld,
        slot: usize,
        alone: bool,
        cfg: Arc<EnvConfig>,
        model: Arc<RobotModel>,
        terrain: EnvTerrain,
        level: usize,
        seed: u64,
    ) -> PupEnv {
        let level = level.min(terrain.levels.len().saturating_sub(1));
        let map = terrain.levels[level].clone();
        let (robot_group, terrain_group) = slot_groups(slot);
        let ground = world.insert_body(RigidBodyBuilder::fixed());
        let terrain_collider = world.insert_collider(
            map.collider()
                .friction(cfg.physics.friction)
                .collision_groups(InteractionGroups::new(
                    terrain_group,
                    robot_group,
                    InteractionTestMode::And,
                )),
            Some(ground),
        );
        let robot = model.spawn(world, cfg.physics.joint_model, Pose::IDENTITY, slot);
        let n = model.num_joints();
        let layout = cfg.obs_layout(&model.joint_names());
        // The feet are looked up only when their air time is rewarded.
        let air_timed_feet = if cfg.task.reward.feet_air_time != 0.0 {
            model.feet()
        } else {
            Vec::new()
        };
        let air_timed = air_timed_feet.len();
        let mut env = PupEnv {
            slot,
            alone,
            ground,
            robot,
            terrain_collider,
            terrain,
            level,
            map,
            layout,
            rng: ChaCha8Rng::seed_from_u64(seed),
            curriculum: Curriculum::new(&cfg.task.curriculum),
            treat: [0.0; 2],
            prev_dist: 0.0,
            step_in_episode: 0,
            episode_steps: cfg.episode_steps(),
            last_action: vec![0.0; n],
            targets: vec![0.0; n],
            max_torques: model.joints.iter().map(|j| j.effort).collect(),
            torques: vec![0.0; n],
            velocity_limited: model.config.enforce_velocity_limits
                && model.joints.iter().any(|j| j.velocity.is_some()),
            state: State {
                q: vec![0.0; n],
                qd: vec![0.0; n],
                ..State::default()
            },
            stats: EnvStats::default(),
            cos_max_tilt: cfg.task.max_tilt_deg.to_radians().cos(),
            kneeling_links: if cfg.task.min_link_height > 0.0 {
                model.kneeling_links()
            } else {
                Vec::new()
            },
            penalised_links: if cfg.task.reward.link_contact != 0.0 {
                model.penalised_links()
            } else {
                Vec::new()
            },
            air_timed_feet,
            feet_air_s: vec![0.0; air_timed],
            feet_were_down: vec![true; air_timed],
            model,
            cfg,
        };
        env.reset(world);
        env
    }

    /// Takes this pup out of `world`: its robot, terrain and ground, last
    /// made first, so that the arena slots they free are the ones a new
    /// pup made next takes, in the same order.
    fn remove_from(&self, world: &mut PhysicsWorld) {
        for &b in self.robot.bodies.iter().rev() {
            world.remove_body(b);
        }
        world.remove_collider(self.terrain_collider);
        world.remove_body(self.ground);
    }

    /// The observation layout.
    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    /// The terrain's genome.
    pub fn genome(&self) -> &TerrainGenome {
        &self.terrain.genome
    }

    /// Index of this env's terrain in the config's `terrains`.
    pub fn terrain_id(&self) -> u32 {
        self.terrain.id
    }

    /// The terrain level this env trains on (0 when `task.terrain_levels`
    /// is off).
    pub fn level(&self) -> usize {
        self.level
    }

    /// Difficulty of the terrain this env trains on now: its genome's, or
    /// its level's under `task.terrain_levels`.
    pub fn level_difficulty(&self) -> f32 {
        self.cfg
            .task
            .terrain_levels
            .level_difficulty(self.terrain.genome.difficulty, self.level)
    }

    /// The heightmap of the level it trains on now.
    pub fn map(&self) -> &HeightMap {
        &self.map
    }

    /// The curriculum state.
    pub fn curriculum(&self) -> &Curriculum {
        &self.curriculum
    }

    /// Lifetime counters.
    pub fn stats(&self) -> EnvStats {
        self.stats
    }

    /// Treat position (x, y), world frame.
    pub fn treat(&self) -> [f32; 2] {
        self.treat
    }

    /// Base position, world frame.
    pub fn base_position(&self) -> [f32; 3] {
        self.state.pos.into()
    }

    /// Its terrain's collider.
    pub fn terrain_collider(&self) -> ColliderHandle {
        self.terrain_collider
    }

    /// The robot's handles in this world.
    pub fn robot(&self) -> &RobotHandles {
        &self.robot
    }

    /// Every link's world pose (position x, y, z and quaternion x, y, z,
    /// w), in the robot model's link order.
    pub fn link_poses(&self, world: &PhysicsWorld) -> Vec<[f32; 7]> {
        self.robot
            .bodies
            .iter()
            .map(|&b| {
                let rb = &world.bodies[b];
                let t = rb.translation();
                let r = rb.rotation();
                [t.x, t.y, t.z, r.x, r.y, r.z, r.w]
            })
            .collect()
    }

    /// Links (model order) with a collider in contact with the terrain.
    pub fn link_contacts(&self, world: &PhysicsWorld) -> Vec<usize> {
        let mut out: Vec<usize> = self
            .robot
            .colliders
            .iter()
            .filter(|&&c| self.touches_ground(world, c))
            .filter_map(|&c| {
                let body = world.colliders[c].parent()?;
                self.robot.bodies.iter().position(|&b| b == body)
            })
            .collect();
        out.dedup();
        out
    }

    /// Whether any collider of link `l` (model order) touches the ground.
    fn link_on_ground(&self, world: &PhysicsWorld, l: usize) -> bool {
        world.bodies[self.robot.bodies[l]]
            .colliders()
            .iter()
            .any(|&c| self.touches_ground(world, c))
    }

    /// legged_gym's feet air time, before its weight and `dt`: over the
    /// feet that touch down this step, the sum of their swings' lengths
    /// less [`FEET_AIR_TIME_TARGET_S`]. A foot counts as down when it
    /// touches the ground now or did at the end of the last step, which
    /// keeps a contact that flickers for a step from counting as a swing
    /// (legged_gym's `contact_filt`).
    fn feet_air_time(&mut self, world: &PhysicsWorld, dt: f32) -> f32 {
        let mut sum = 0.0;
        for (k, &l) in self.air_timed_feet.iter().enumerate() {
            let down = self.link_on_ground(world, l);
            let counts_down = down || self.feet_were_down[k];
            self.feet_air_s[k] += dt;
            if counts_down {
                if self.feet_air_s[k] > dt {
                    sum += self.feet_air_s[k] - FEET_AIR_TIME_TARGET_S;
                }
                self.feet_air_s[k] = 0.0;
            }
            self.feet_were_down[k] = down;
        }
        sum
    }

    /// How many `robot.penalised` links touch the ground.
    fn penalised_on_ground(&self, world: &PhysicsWorld) -> usize {
        self.penalised_links
            .iter()
            .filter(|&&l| self.link_on_ground(world, l))
            .count()
    }

    /// Whether collider `c` is in contact with the terrain.
    fn touches_ground(&self, world: &PhysicsWorld, c: ColliderHandle) -> bool {
        world
            .narrow_phase
            .contact_pair(c, self.terrain_collider)
            .is_some_and(|p| p.has_any_active_contact())
    }

    /// Joint angles of the last step.
    pub fn joint_positions(&self) -> &[f32] {
        &self.state.q
    }

    /// Each motor's torque bound under the velocity limits: its effort, or
    /// 0 for a joint at or past its limit whose PD torque would speed it up
    /// further. Whether any bound changed.
    fn limit_torques(&mut self) -> bool {
        let (kp, kd) = (self.model.config.kp, self.model.config.kd);
        let mut changed = false;
        for (i, spec) in self.model.joints.iter().enumerate() {
            let qd = self.state.qd[i];
            let speeding_up = (kp * (self.targets[i] - self.state.q[i]) - kd * qd) * qd > 0.0;
            let max = match spec.velocity {
                Some(v) if qd.abs() >= v && speeding_up => 0.0,
                _ => spec.effort,
            };
            changed |= max != self.max_torques[i];
            self.max_torques[i] = max;
        }
        changed
    }

    /// The torques the explicit PD law applied at the last physics step,
    /// N·m (zeros under the implicit law).
    pub fn applied_torques(&self) -> &[f32] {
        &self.torques
    }

    /// Joint velocities of the last step, rad/s.
    pub fn joint_velocities(&self) -> &[f32] {
        &self.state.qd
    }

    /// Moves the base horizontally to `(x, y)`, keeping its height above the
    /// terrain and its velocity (for tests and demonstrations).
    pub fn place_base(&mut self, world: &mut PhysicsWorld, x: f32, y: f32) {
        let dz = self.map.height_at(x, y) - self.map.height_at(self.state.pos.x, self.state.pos.y);
        let shift = Vector::new(x - self.state.pos.x, y - self.state.pos.y, dz);
        for &b in &self.robot.bodies {
            let rb = &mut world.bodies[b];
            let mut p = *rb.position();
            p.translation += shift;
            rb.set_position(p, true);
        }
        self.robot.sync_multibody_root(world);
        self.read_state(world);
    }

    /// Overwrites the base's linear velocity (tests use it to force a
    /// non-finite state).
    pub fn set_base_velocity(&mut self, world: &mut PhysicsWorld, v: [f32; 3]) {
        world.bodies[self.robot.base].set_linvel(Vector::from(v), true);
    }

    /// Starts a new episode: robot in its default stance at the centre with
    /// a random heading, and a treat at the curriculum distance.
    pub fn reset(&mut self, world: &mut PhysicsWorld) {
        self.reset_episode(world);
    }

    /// The env rebuilt with `seed` in `slot` of `world` (a fresh world:
    /// rapier keeps solver and contact caches across a reset, so only a new
    /// world is a function of the seed), on this one's level, keeping the
    /// curriculum distance and the counters, on a fresh episode: after a
    /// restart an env's future depends only on the seeds, the order the
    /// world's pups were made in and [`PupEnv::snapshot`], which is what
    /// makes a resumed training run exact.
    pub fn restarted_in(
        &self,
        world: &mut PhysicsWorld,
        slot: usize,
        alone: bool,
        seed: u64,
    ) -> PupEnv {
        let mut env = PupEnv::new_in(
            world,
            slot,
            alone,
            self.cfg.clone(),
            self.model.clone(),
            self.terrain.clone(),
            self.level,
            seed,
        );
        env.restore(world, &self.snapshot());
        env.reset_episode(world);
        env
    }

    /// What outlives episodes: the curriculum distance, the terrain level
    /// and the counters.
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            distance: self.curriculum.distance(),
            stats: self.stats,
            level: self.level as u32,
        }
    }

    /// Restores a [`PupEnv::snapshot`]; the distance takes effect at the
    /// next episode, a different level at once (a new world on its map and
    /// a new episode).
    pub fn restore(&mut self, world: &mut PhysicsWorld, s: &EnvSnapshot) {
        self.curriculum.set_distance(s.distance);
        self.stats = s.stats;
        let level = (s.level as usize).min(self.terrain.levels.len() - 1);
        if level != self.level {
            self.move_to_level(world, level, s.distance);
        }
    }

    /// Rebuilds the pup on `level`'s map and starts a new episode with the
    /// treat at `distance`, keeping the random stream and the counters. The
    /// pup is made anew rather than given a swapped collider: alone, in a
    /// fresh world, so that its future is the same whether it reached the
    /// level by playing or by a restart from a snapshot; in a shared world,
    /// taken out and made again in its slot (the others' physics goes on).
    fn move_to_level(&mut self, world: &mut PhysicsWorld, level: usize, distance: f32) {
        let snapshot = EnvSnapshot {
            level: level as u32,
            distance,
            ..self.snapshot()
        };
        let rng = self.rng.clone();
        if self.alone {
            *world = new_world(&self.cfg);
        } else {
            self.remove_from(world);
        }
        *self = PupEnv::new_in(
            world,
            self.slot,
            self.alone,
            self.cfg.clone(),
            self.model.clone(),
            self.terrain.clone(),
            level,
            0,
        );
        self.rng = rng;
        self.restore(world, &snapshot);
        self.reset_episode(world);
    }

    /// The level after an episode whose farthest fetched treat had spawned
    /// `farthest` m away (0: none), under `task.terrain_levels`.
    fn next_level(&self, farthest: f32) -> usize {
        let levels = &self.cfg.task.terrain_levels;
        let top = self.terrain.levels.len() - 1;
        if top == 0 {
            self.level
        } else if farthest >= levels.promote_distance {
            (self.level + 1).min(top)
        } else if farthest < levels.demote_distance {
            self.level.saturating_sub(1)
        } else {
            self.level
        }
    }

    fn reset_episode(&mut self, world: &mut PhysicsWorld) {
        let yaw = self
            .rng
            .random_range(-std::f32::consts::PI..std::f32::consts::PI);
        // Stand above the highest ground under the footprint.
        let mut ground = f32::NEG_INFINITY;
        for dx in [-0.3, 0.0, 0.3] {
            for dy in [-0.2, 0.0, 0.2] {
                ground = ground.max(self.map.height_at(dx, dy));
            }
        }
        let base = Pose::from_parts(
            Vector::new(0.0, 0.0, ground + self.model.config.spawn_height),
            Rotation::from_rotation_z(yaw),
        );
        self.robot.reset(world, base);
        let defaults: Vec<f32> = self.model.joints.iter().map(|j| j.default_pos).collect();
        for (max, j) in self.max_torques.iter_mut().zip(&self.model.joints) {
            *max = j.effort;
        }
        self.robot.set_targets(
            world,
            &defaults,
            &self.max_torques,
            self.model.config.kp,
            self.model.config.kd,
        );
        self.last_action.fill(0.0);
        self.step_in_episode = 0;
        // Every foot starts the episode standing.
        self.feet_air_s.fill(0.0);
        self.feet_were_down.fill(true);
        self.read_state(world);
        let d = self.curriculum.distance();
        self.spawn_treat(d);
    }

    /// Places the next treat `d` from the base, heading within the cone.
    fn spawn_treat(&mut self, d: f32) {
        let half_cone = 0.5 * self.cfg.task.curriculum.cone_deg.to_radians();
        let yaw = self.yaw();
        let limit = 0.5 * self.map.size() - 1.0;
        let (x, y) = (self.state.pos.x, self.state.pos.y);
        let mut treat = None;
        for attempt in 0..16 {
            // After a few misses, widen to any heading that stays on the map.
            let spread = if attempt < 8 {
                half_cone
            } else {
                std::f32::consts::PI
            };
            let heading = yaw
                + if spread > 0.0 {
                    self.rng.random_range(-spread..=spread)
                } else {
                    0.0
                };
            let t = [x + d * heading.cos(), y + d * heading.sin()];
            if t[0].abs() < limit && t[1].abs() < limit {
                treat = Some(t);
                break;
            }
        }
        self.treat = treat.unwrap_or_else(|| {
            // Toward the centre: always on the map, since d_max fits it.
            let heading = (-y).atan2(-x);
            [x + d * heading.cos(), y + d * heading.sin()]
        });
        self.prev_dist = self.treat_distance();
    }

    fn yaw(&self) -> f32 {
        let fwd = self.state.rot * Vector::X;
        fwd.y.atan2(fwd.x)
    }

    fn treat_distance(&self) -> f32 {
        let dx = self.treat[0] - self.state.pos.x;
        let dy = self.treat[1] - self.state.pos.y;
        (dx * dx + dy * dy).sqrt()
    }

    fn read_state(&mut self, world: &PhysicsWorld) {
        let base = &world.bodies[self.robot.base];
        self.state.pos = base.translation();
        self.state.rot = *base.rotation();
        self.state.linvel = base.linvel();
        self.state.angvel = base.angvel();
        self.robot
            .read_joints(world, &mut self.state.q, &mut self.state.qd);
    }

    /// Applies `action`, steps physics `decimation` times, writes the next
    /// observation into `obs` (after an automatic reset when the episode
    /// ended) and returns the step's reward and flags. For a pup alone in
    /// `world`; pups that share one are stepped together by [`step_world`].
    pub fn step(&mut self, world: &mut PhysicsWorld, action: &[f32], obs: &mut [f32]) -> StepInfo {
        self.step_keeping_final(world, action, obs, None)
    }

    /// [`PupEnv::step`], also writing into `final_obs`, when the episode
    /// ended, its last observation (before the reset; after a non-finite
    /// state, which has none, the first one of the next episode).
    ///
    /// # Panics
    /// When the pup shares its world: a step of that world moves the
    /// others too ([`step_world`] steps them all).
    pub fn step_keeping_final(
        &mut self,
        world: &mut PhysicsWorld,
        action: &[f32],
        obs: &mut [f32],
        final_obs: Option<&mut [f32]>,
    ) -> StepInfo {
        assert!(
            self.alone,
            "one pup of a shared world cannot be stepped alone (physics.pups_per_world > 1)"
        );
        let mut info = [StepInfo::default()];
        step_world(
            world,
            std::slice::from_mut(self),
            action,
            obs,
            final_obs,
            &mut info,
        );
        info[0]
    }

    /// Before the physics steps of a policy step: the PD targets from
    /// `action`. Returns the action-rate sum the reward needs.
    fn begin_step(&mut self, world: &mut PhysicsWorld, action: &[f32]) -> f32 {
        let rc = &self.model.config;
        let (kp, kd) = (rc.kp, rc.kd);
        let mut action_rate = 0.0;
        for (i, (&a, spec)) in action.iter().zip(&self.model.joints).enumerate() {
            // A non-finite action is treated as zero rather than fed to physics.
            let a = if a.is_finite() {
                a.clamp(-rc.action_clip, rc.action_clip)
            } else {
                0.0
            };
            action_rate += (a - self.last_action[i]).powi(2);
            self.last_action[i] = a;
            self.targets[i] =
                (spec.default_pos + rc.action_scale * a).clamp(spec.lower, spec.upper);
        }
        if self.velocity_limited {
            self.limit_torques();
        }
        self.robot
            .set_targets(world, &self.targets, &self.max_torques, kp, kd);
        action_rate
    }

    /// Before physics step `k` of a policy step.
    fn before_physics(&mut self, world: &mut PhysicsWorld, k: u32) {
        let explicit = self.model.config.pd_law == PdLaw::Explicit;
        // A light shin reaches 40 rad/s within one policy step, so the
        // velocity limits are checked at every physics step: no torque
        // that would speed a joint past its limit, and after the step
        // (below) what contacts and gravity added is taken off again.
        // The explicit PD law needs the joint state at every physics
        // step anyway.
        if k > 0 && (self.velocity_limited || explicit) {
            self.robot
                .read_joints(world, &mut self.state.q, &mut self.state.qd);
            if self.velocity_limited && self.limit_torques() {
                self.robot.set_max_torques(world, &self.max_torques);
            }
        }
        if explicit {
            let gains = (self.model.config.kp, self.model.config.kd);
            self.robot.apply_pd_torques(
                world,
                &self.state.q,
                &self.state.qd,
                &self.targets,
                &self.max_torques,
                gains,
                &mut self.torques,
            );
        }
    }

    /// After a physics step that left the pup finite.
    fn after_physics(&mut self, world: &mut PhysicsWorld) {
        if self.velocity_limited {
            self.robot
                .clamp_joint_speeds(world, self.model.joints.iter().map(|j| j.velocity));
        }
    }

    /// Whether rapier quarantined (rolled back and disabled, for a state
    /// gone non-finite) a body or collider of this pup in the last step.
    fn quarantined(&self, world: &PhysicsWorld) -> bool {
        let q = world.quarantine();
        q.bodies().iter().any(|b| self.robot.bodies.contains(b))
            || q.colliders()
                .iter()
                .any(|c| self.robot.colliders.contains(c) || *c == self.terrain_collider)
    }

    /// After the physics steps of a policy step: reward, termination, the
    /// next observation.
    fn end_step(
        &mut self,
        world: &mut PhysicsWorld,
        action_rate: f32,
        quarantined: bool,
        obs: &mut [f32],
        final_obs: Option<&mut [f32]>,
    ) -> StepInfo {
        let (kp, kd) = (self.model.config.kp, self.model.config.kd);
        self.read_state(world);
        self.step_in_episode += 1;

        let mut info = StepInfo::default();
        if quarantined || !self.state.is_finite() {
            self.stats.nan_resets += 1;
            info.nan_reset = true;
            info.done = true;
            info.end = Some(EpisodeEnd::NonFinite);
            self.end_episode(world, EpisodeEnd::NonFinite);
            self.write_obs(obs);
            if let Some(f) = final_obs {
                f.copy_from_slice(obs);
            }
            return info;
        }

        let dt = self.cfg.policy_dt();
        let air_time = self.feet_air_time(world, dt);
        let w = &self.cfg.task.reward;
        let mut torque_sq = 0.0;
        for (i, &max) in self.max_torques.iter().enumerate() {
            let tau =
                (kp * (self.targets[i] - self.state.q[i]) - kd * self.state.qd[i]).clamp(-max, max);
            torque_sq += tau * tau;
        }
        let gravity = self.state.rot.inverse() * Vector::NEG_Z;
        let dist = self.treat_distance();
        let mut terms = RewardTerms {
            progress: w.progress * (self.prev_dist - dist),
            alive: w.alive * dt,
            torque: -w.torque * torque_sq * dt,
            action_rate: -w.action_rate * action_rate * dt,
            orientation: -w.orientation * (gravity.x * gravity.x + gravity.y * gravity.y) * dt,
            fetch: 0.0,
            termination: 0.0,
            link_contact: -w.link_contact * self.penalised_on_ground(world) as f32 * dt,
            feet_air_time: w.feet_air_time * air_time * dt,
        };
        self.prev_dist = dist;
        if dist < self.cfg.task.curriculum.epsilon {
            terms.fetch = w.fetch;
            info.fetched = true;
            self.stats.fetches += 1;
            let next = self.curriculum.on_fetch();
            self.spawn_treat(next);
        }

        let half = 0.5 * self.map.size() - 0.5;
        let base_contact = self.touches_ground(world, self.robot.base_collider);
        let tilted = -gravity.z < self.cos_max_tilt;
        let off_map = self.state.pos.x.abs() > half || self.state.pos.y.abs() > half;
        let fell = self.state.pos.z < self.map.height_at(self.state.pos.x, self.state.pos.y) - 0.5;
        let clearance = self.cfg.task.min_link_height;
        info.knelt = self.kneeling_links.iter().copied().find(|&l| {
            let t = world.bodies[self.robot.bodies[l]].translation();
            t.z - self.map.height_at(t.x, t.y) < clearance
        });
        info.end = if fell {
            Some(EpisodeEnd::Fell)
        } else if off_map {
            Some(EpisodeEnd::OffMap)
        } else if tilted {
            Some(EpisodeEnd::Tilt)
        } else if base_contact {
            Some(EpisodeEnd::BaseContact)
        } else if info.knelt.is_some() {
            Some(EpisodeEnd::Knee)
        } else if self.step_in_episode >= self.episode_steps {
            Some(EpisodeEnd::TimeLimit)
        } else {
            None
        };
        info.done = base_contact || tilted || off_map || fell || info.knelt.is_some();
        info.truncated = info.end == Some(EpisodeEnd::TimeLimit);
        if info.done {
            terms.termination = -self.cfg.task.reward.termination;
        }
        info.terms = terms;
        info.reward = terms.total();
        // `end` is set exactly when the episode is done or truncated.
        if let Some(end) = info.end {
            if let Some(f) = final_obs {
                self.write_obs(f);
            }
            self.end_episode(world, end);
        }
        self.write_obs(obs);
        info
    }

    fn end_episode(&mut self, world: &mut PhysicsWorld, end: EpisodeEnd) {
        self.stats.episodes += 1;
        let next = self.next_level(self.curriculum.farthest_this_episode());
        self.stats.last_episode_fetches = self.curriculum.on_episode_end();
        self.stats.last_episode_end = Some(end);
        if next == self.level {
            self.reset(world);
        } else {
            // The treat curriculum starts again on the new level: carried
            // over, a `d` of 8 m would make the first episode there a climb
            // of the whole pyramid, and its likely miss a move straight
            // back (measured: envs then stayed on levels 0–4 of 10).
            self.move_to_level(world, next, self.cfg.task.curriculum.d_init);
        }
    }

    /// Writes the current observation (layout in `pedigree_proto::obs`).
    pub fn write_obs(&self, obs: &mut [f32]) {
        let s = &self.state;
        let inv = s.rot.inverse();
        let gravity = inv * Vector::NEG_Z;
        let lin = inv * s.linvel;
        let ang = inv * s.angvel;
        let mut k = 0;
        let mut put = |v: f32| {
            obs[k] = v;
            k += 1;
        };
        for v in [gravity.x, gravity.y, gravity.z] {
            put(v);
        }
        for v in [lin.x, lin.y, lin.z] {
            put(v * scales::LIN_VEL);
        }
        for v in [ang.x, ang.y, ang.z] {
            put(v * scales::ANG_VEL);
        }
        for (q, spec) in s.q.iter().zip(&self.model.joints) {
            put((q - spec.default_pos) * scales::JOINT_POS);
        }
        for qd in &s.qd {
            put(qd * scales::JOINT_VEL);
        }
        for a in &self.last_action {
            put(*a);
        }
        let yaw = self.yaw();
        let (sin, cos) = yaw.sin_cos();
        let dx = self.treat[0] - s.pos.x;
        let dy = self.treat[1] - s.pos.y;
        put((cos * dx + sin * dy) * scales::TREAT);
        put((-sin * dx + cos * dy) * scales::TREAT);
        put((dx * dx + dy * dy).sqrt() * scales::TREAT);
        let (nx, ny) = (self.layout.scan_nx, self.layout.scan_ny);
        let spacing = self.cfg.obs.scan_spacing;
        for i in 0..nx {
            let fx = (i as f32 - 0.5 * (nx as f32 - 1.0)) * spacing;
            for j in 0..ny {
                let fy = (j as f32 - 0.5 * (ny as f32 - 1.0)) * spacing;
                let wx = s.pos.x + cos * fx - sin * fy;
                let wy = s.pos.y + sin * fx + cos * fy;
                let h = s.pos.z - scales::HEIGHT_OFFSET - self.map.height_at(wx, wy);
                put(h.clamp(-1.0, 1.0) * scales::HEIGHT);
            }
        }
        debug_assert_eq!(k, self.layout.obs_dim());
    }
}

/// Steps every pup of one world once: each with its slice of `actions`
/// (`envs.len() × action_dim`), physics `decimation` times for all of them
/// together, then each one's reward, flags and next observation into its
/// rows of `obs` (and of `final_obs`, as [`PupEnv::step_keeping_final`]
/// writes them) and `infos`. The pups must be every pup of `world`.
pub fn step_world(
    world: &mut PhysicsWorld,
    envs: &mut [PupEnv],
    actions: &[f32],
    obs: &mut [f32],
    mut final_obs: Option<&mut [f32]>,
    infos: &mut [StepInfo],
) {
    let n = envs.len();
    let a = actions.len() / n.max(1);
    let d = obs.len() / n.max(1);
    let decimation = envs.first().map_or(0, |e| e.cfg.physics.decimation);
    let mut rates = [0.0f32; pedigree_proto::config::MAX_PUPS_PER_WORLD as usize];
    let mut quarantined = [false; pedigree_proto::config::MAX_PUPS_PER_WORLD as usize];
    for (i, env) in envs.iter_mut().enumerate() {
        rates[i] = env.begin_step(world, &actions[i * a..(i + 1) * a]);
    }
    for k in 0..decimation {
        for (i, env) in envs.iter_mut().enumerate() {
            if !quarantined[i] {
                env.before_physics(world, k);
            }
        }
        world.step();
        // Rapier quarantines (rolls back and disables) bodies whose state
        // went non-finite; that counts as non-finite here too. A pup alone
        // in its world stops there; in a shared one the others go on.
        let any = !world.quarantine().is_empty();
        for (i, env) in envs.iter_mut().enumerate() {
            if quarantined[i] {
                continue;
            }
            if any && env.quarantined(world) {
                quarantined[i] = true;
            } else {
                env.after_physics(world);
            }
        }
        if quarantined[..n].iter().all(|&q| q) {
            break;
        }
    }
    for (i, env) in envs.iter_mut().enumerate() {
        let f = final_obs.as_deref_mut().map(|f| &mut f[i * d..(i + 1) * d]);
        infos[i] = env.end_step(
            world,
            rates[i],
            quarantined[i],
            &mut obs[i * d..(i + 1) * d],
            f,
        );
    }
}
