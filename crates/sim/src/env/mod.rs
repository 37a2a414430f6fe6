//! One pup: PD control, observation, reward, termination and the treat
//! curriculum. A pup lives in a rapier world that it may share with other
//! pups (`physics.pups_per_world`): the world is not its own, so every
//! method that touches physics takes it, and stepping is split into the
//! phases a shared world needs (before physics, around each physics step,
//! after physics; see [`step_world`]).

mod episode;
mod obs;
mod rewards;
pub(crate) mod saved;
mod step;

pub use step::step_world;

use std::sync::Arc;

use pedigree_proto::episode::EpisodeEnd;
use pedigree_proto::obs::scales;
use pedigree_proto::{EnvConfig, ObsLayout, PdLaw, RewardTerms, TerrainGenome};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use crate::curriculum::Curriculum;
use crate::robot::{slot_groups, RobotHandles, RobotModel};
use crate::terrain::HeightMap;

/// The swing a foot's touchdown is rewarded against by
/// `task.reward.feet_air_time`, s: legged_gym's 0.5 s, used there for
/// ANYmal and the A1 alike.
pub const FEET_AIR_TIME_TARGET_S: f32 = 0.5;

/// What one policy step of one env produced besides its observation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepInfo {
    /// The reward.
    pub reward: f32,
    /// A treat was fetched this step.
    pub fetched: bool,
    /// The episode ended because this link's frame (a knee: neither the
    /// base nor a foot; model order) came within `task.min_link_height` of
    /// the ground.
    pub knelt: Option<usize>,
    /// Why the episode ended, on the step that ended it: the one source of
    /// [`StepInfo::terminated`], [`StepInfo::truncated`] and
    /// [`StepInfo::nan_reset`].
    pub end: Option<EpisodeEnd>,
    /// The weighted reward terms.
    pub terms: RewardTerms,
}

impl StepInfo {
    /// The episode terminated (fall, base contact, a knee down, off the
    /// map, non-finite state): an end that is not the time limit.
    pub fn terminated(&self) -> bool {
        self.end.is_some_and(|e| e != EpisodeEnd::TimeLimit)
    }

    /// The episode hit its time limit (not a termination).
    pub fn truncated(&self) -> bool {
        self.end == Some(EpisodeEnd::TimeLimit)
    }

    /// The state went non-finite; the env was reset.
    pub fn nan_reset(&self) -> bool {
        self.end == Some(EpisodeEnd::NonFinite)
    }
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
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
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
        let robot = model.spawn(
            world,
            cfg.physics.joint_model,
            cfg.physics.motors_apart,
            Pose::IDENTITY,
            slot,
        );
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

    /// Joint angles of the last step.
    pub fn joint_positions(&self) -> &[f32] {
        &self.state.q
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
}
