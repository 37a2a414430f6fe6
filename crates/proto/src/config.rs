//! The environment config: one TOML file, typed, with unknown fields refused
//! and every range checked. Errors name the file and the dotted field.
//!
//! Every section has defaults, so `EnvConfig::default()` is the embedded
//! default and a file only states what it changes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{
    check_range, parse_toml, read_config_text, resolve_beside, ConfigError, FieldError,
};
use crate::obs::ObsLayout;
use crate::terrain::{TerrainGenome, TerrainKind};

/// How the robot's joints are simulated (see docs/performance.md
/// for the measurement behind the default).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum JointModel {
    /// Maximal coordinates, joints as constraints: fast, small drift.
    #[default]
    Impulse,
    /// Reduced coordinates (Featherstone): exact joints, slower.
    Multibody,
}

/// Where the PD law `τ = clip(Kp·(q* − q) − Kd·q̇, ±effort)` is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PdLaw {
    /// Inside rapier's joint motors (force-based): implicit in the solver,
    /// but rapier solves a joint with a motor only in scalar form.
    #[default]
    Implicit,
    /// By pedigree before every physics step, as equal and opposite
    /// torques on each joint's two bodies (legged_gym's way): no motor
    /// rows, so the joints can share the solver's SIMD lanes. Impulse
    /// joints only.
    Explicit,
}

impl PdLaw {
    fn is_implicit(&self) -> bool {
        *self == PdLaw::Implicit
    }
}

/// How a mesh in a URDF `<collision>` becomes a collision shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MeshCollision {
    /// Its convex hull: one convex shape, cheap against the terrain.
    #[default]
    ConvexHull,
    /// A convex decomposition (V-HACD): closer to a concave mesh, slower to
    /// collide, and slow to make, so made once per mesh and kept on disk
    /// (`pedigree_sim::decomposition`).
    ConvexDecomposition,
    /// Its oriented bounding box.
    Box,
    /// The triangles as they are: exact, and the slowest against a
    /// heightfield.
    TriMesh,
}

/// Rapier's PGS iterations per solver iteration: a count, or `"auto"`,
/// chosen when the env is built: the embedded pup's 8 (measured, and
/// fastest), for another robot the fewest of 8, 16 and 32 with which it
/// holds its default pose (`pedigree_sim::solver`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PgsIterations {
    /// Chosen per robot when the env is built.
    #[default]
    Auto,
    /// This many.
    Count(u32),
}

impl PgsIterations {
    /// The count; `"auto"` not yet chosen counts as the pup's 8.
    pub fn count(self) -> u32 {
        match self {
            PgsIterations::Auto => PgsIterations::PUP,
            PgsIterations::Count(n) => n,
        }
    }

    /// What `"auto"` is for the embedded pup.
    pub const PUP: u32 = 8;
}

impl std::fmt::Display for PgsIterations {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PgsIterations::Auto => write!(f, "auto"),
            PgsIterations::Count(n) => write!(f, "{n}"),
        }
    }
}

impl Serialize for PgsIterations {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            PgsIterations::Auto => s.serialize_str("auto"),
            PgsIterations::Count(n) => s.serialize_u32(*n),
        }
    }
}

impl<'de> Deserialize<'de> for PgsIterations {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = PgsIterations;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "a count of iterations or \"auto\"")
            }
            fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<PgsIterations, E> {
                u32::try_from(n)
                    .map(PgsIterations::Count)
                    .map_err(|_| E::custom(format!("{n} iterations is too many")))
            }
            fn visit_i64<E: serde::de::Error>(self, n: i64) -> Result<PgsIterations, E> {
                u64::try_from(n)
                    .map_err(|_| E::custom(format!("{n} iterations: the count must be positive")))
                    .and_then(|n| self.visit_u64(n))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<PgsIterations, E> {
                match v {
                    "auto" => Ok(PgsIterations::Auto),
                    _ => Err(E::custom(format!(
                        "`{v}` is neither a count of iterations nor \"auto\""
                    ))),
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// Physics stepping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// Physics time step, s.
    pub dt: f32,
    /// Physics steps per policy step.
    pub decimation: u32,
    /// Rapier solver iterations (substeps) per physics step.
    pub solver_iterations: u32,
    /// Rapier PGS iterations inside each solver iteration, or `"auto"`
    /// (the default): see [`PgsIterations`].
    pub pgs_iterations: PgsIterations,
    /// Joint formulation.
    pub joint_model: JointModel,
    /// Friction coefficient of feet and ground.
    pub friction: f32,
    /// Pups that share one rapier world (1 to [`MAX_PUPS_PER_WORLD`]),
    /// each on its own terrain collider, kept apart by collision groups.
    /// Packed, their joints fill the solver's SIMD lanes (rapier batches a
    /// colour of joints only from 64 up, and never a joint with a motor, so
    /// packing pays with `robot.pd_law = "explicit"`). `num_envs` must be a
    /// multiple of it. Not written when 1, so stored configs read back as
    /// they were.
    #[serde(skip_serializing_if = "is_one")]
    pub pups_per_world: u32,
}

/// The most pups one world holds: each needs two of rapier's 32 collision
/// group bits (its robot's and its terrain's).
pub const MAX_PUPS_PER_WORLD: u32 = 16;

fn is_one(n: &u32) -> bool {
    *n == 1
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        PhysicsConfig {
            dt: 0.005,
            decimation: 4,
            // One substep of eight PGS iterations: as stable as four substeps
            // for impulse joints and ~25% cheaper (docs/performance.md).
            solver_iterations: 1,
            pgs_iterations: PgsIterations::Auto,
            joint_model: JointModel::Impulse,
            friction: 1.0,
            pups_per_world: 1,
        }
    }
}

/// The robot: its URDF and its PD controller,
/// `τ = clip(Kp·(scale·a + q0 − q) − Kd·q̇, ±effort)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// URDF file; relative paths are relative to the config file. `None`
    /// uses the pup shipped in `configs/robots/pup.urdf` (embedded).
    pub urdf: Option<PathBuf>,
    /// Proportional gain, N·m/rad.
    pub kp: f32,
    /// Derivative gain, N·m·s/rad.
    pub kd: f32,
    /// Where the PD law is applied. Not written when implicit, so configs
    /// stored before it existed read back as they were.
    #[serde(skip_serializing_if = "PdLaw::is_implicit")]
    pub pd_law: PdLaw,
    /// Action → joint-target scale, rad.
    pub action_scale: f32,
    /// Actions are clipped to ±this before use.
    pub action_clip: f32,
    /// Default joint angles q0 by joint name, rad. Every actuated joint
    /// needs one; with the embedded pup (`urdf` unset) the joints not named
    /// keep [`RobotConfig::pup_stance`], and no other robot inherits it.
    pub default_joint_pos: BTreeMap<String, f32>,
    /// Effort limits by joint name, N·m, for joints whose URDF has none
    /// (or to override it); a joint with neither is an error.
    pub effort_limits: BTreeMap<String, f32>,
    /// Velocity limits by joint name, rad/s, for joints whose URDF has none
    /// (or to override it); a joint with neither has none.
    pub velocity_limits: BTreeMap<String, f32>,
    /// Enforce the velocity limits: at every physics step a joint at or
    /// past its limit gets no torque that would speed it up further
    /// (braking keeps the full effort), and after the step one still over
    /// it is slowed to it. Off by default, as in legged_gym: the pup's
    /// calibrated gaits swing joints past its URDF's 20 rad/s.
    pub enforce_velocity_limits: bool,
    /// How meshes in `<collision>` elements become collision shapes (STL,
    /// OBJ and Collada files, relative to the URDF; `scale` honoured).
    pub mesh_collision: MeshCollision,
    /// Height of the base above the terrain at spawn, m.
    pub spawn_height: f32,
    /// The feet, by link name: the links meant to touch the ground.
    /// Empty (the default): guessed, the lowest colliding leaves of the
    /// kinematic tree in the default pose (`pedigree robot check` prints
    /// them).
    pub feet: Vec<String>,
    /// The knees, by link name: links whose frame within
    /// `task.min_link_height` of the ground ends an episode. Empty (the
    /// default): guessed, every colliding link but the base and the feet.
    pub knees: Vec<String>,
    /// Links whose collision shapes touching the ground cost
    /// `task.reward.link_contact` per second each (thighs, a belly plate).
    /// Empty (the default): none, since a stock robot's shins often rest
    /// on the ground beside its toes.
    pub penalised: Vec<String>,
}

impl RobotConfig {
    /// The embedded pup's stance, rad by joint name (also in
    /// `configs/robots/pup.toml`).
    pub fn pup_stance() -> BTreeMap<String, f32> {
        let mut q0 = BTreeMap::new();
        for leg in ["fl", "fr", "rl", "rr"] {
            let abduction = if leg.ends_with('l') { 0.1 } else { -0.1 };
            let thigh = if leg.starts_with('f') { 0.8 } else { 1.0 };
            q0.insert(format!("{leg}_hip"), abduction);
            q0.insert(format!("{leg}_thigh"), thigh);
            q0.insert(format!("{leg}_calf"), -1.5);
        }
        q0
    }

    /// The default pose asked for, by joint name: the config's own, over
    /// the pup's stance when the robot is the embedded pup.
    pub fn stance(&self) -> BTreeMap<String, f32> {
        let mut q0 = if self.urdf.is_none() {
            RobotConfig::pup_stance()
        } else {
            BTreeMap::new()
        };
        q0.extend(self.default_joint_pos.iter().map(|(k, v)| (k.clone(), *v)));
        q0
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            urdf: None,
            kp: 40.0,
            kd: 1.0,
            pd_law: PdLaw::Implicit,
            action_scale: 0.25,
            action_clip: 10.0,
            default_joint_pos: BTreeMap::new(),
            effort_limits: BTreeMap::new(),
            velocity_limits: BTreeMap::new(),
            enforce_velocity_limits: false,
            mesh_collision: MeshCollision::ConvexHull,
            spawn_height: 0.34,
            feet: Vec::new(),
            knees: Vec::new(),
            penalised: Vec::new(),
        }
    }
}

/// The treat curriculum of PG-1 eq. 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurriculumConfig {
    /// Treat distance of a new env, m.
    pub d_init: f32,
    /// Floor of the distance, m.
    pub d_min: f32,
    /// Ceiling of the distance, m (the map must hold it).
    pub d_max: f32,
    /// Step Δ by which a fetch grows and a missed episode shrinks `d`, m.
    pub delta: f32,
    /// A treat is fetched when the base is within ε of it (horizontally), m.
    pub epsilon: f32,
    /// A new treat's heading is uniform within ± half this cone around the
    /// base's heading, degrees (360 = any direction).
    pub cone_deg: f32,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        CurriculumConfig {
            d_init: 1.0,
            d_min: 0.5,
            d_max: 8.0,
            delta: 0.5,
            epsilon: 0.25,
            cone_deg: 90.0,
        }
    }
}

/// A terrain-difficulty curriculum per env, as legged_gym's terrain levels:
/// an env on a terrain of difficulty D trains on one of `levels` copies of
/// it, at difficulties D·k/(levels − 1) for k = 0 … levels − 1, starting at
/// the easiest; an episode that fetched a treat spawned at least
/// `promote_distance` away moves it one level up, one that fetched none
/// spawned at least `demote_distance` away one level down. It gives a
/// policy a gradient toward terrain it cannot yet cross (a stair it cannot
/// climb), where the treat curriculum alone stalls. Scoring always uses the
/// terrain as configured, never a level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerrainLevelsConfig {
    /// Levels per terrain; 0 or 1 turns the curriculum off (every env on
    /// its terrain as given).
    pub levels: u32,
    /// A fetch of a treat spawned at least this far away moves the env up
    /// at the end of its episode, m.
    pub promote_distance: f32,
    /// An episode that fetched no treat spawned at least this far away
    /// moves the env down, m.
    pub demote_distance: f32,
    /// Envs start on a level drawn from 0 … `max_init_level` (at most
    /// `levels − 1`), each from its own seed, as legged_gym's
    /// `max_init_terrain_level`: some envs train on harder steps from the
    /// first iteration instead of all climbing from level 0. 0 starts
    /// every env on the easiest level.
    #[serde(skip_serializing_if = "is_zero")]
    pub max_init_level: u32,
}

fn is_zero(v: &u32) -> bool {
    *v == 0
}

impl Default for TerrainLevelsConfig {
    fn default() -> Self {
        TerrainLevelsConfig {
            levels: 0,
            promote_distance: 3.0,
            demote_distance: 1.5,
            max_init_level: 0,
        }
    }
}

impl TerrainLevelsConfig {
    /// Whether envs move between levels.
    pub fn enabled(&self) -> bool {
        self.levels >= 2
    }

    /// Whether this is the default (off, default thresholds): such a
    /// section is left out of a serialised job, so that workers built
    /// before terrain levels existed still read jobs that do not use them.
    pub fn is_default(&self) -> bool {
        *self == TerrainLevelsConfig::default()
    }

    /// The level an env with this per-env `seed` starts on: 0 …
    /// `max_init_level` (clamped to the top level, for a config that was
    /// not validated), a pure function of the seed so that a job's envs
    /// start alike on every run.
    pub fn initial_level(&self, seed: u64) -> usize {
        if !self.enabled() || self.max_init_level == 0 {
            return 0;
        }
        let top = self.max_init_level.min(self.levels - 1) as u64;
        // A multiplicative hash, not the env's own random stream, so that
        // drawing the level leaves the episodes' randomness untouched.
        (seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 33) as usize % (top as usize + 1)
    }

    /// The difficulty of `level` of a terrain whose genome has
    /// `difficulty`: the genome's own when the curriculum is off.
    pub fn level_difficulty(&self, difficulty: f32, level: usize) -> f32 {
        if self.enabled() {
            difficulty * level as f32 / (self.levels - 1) as f32
        } else {
            difficulty
        }
    }

    /// The terrains an env of `genome` trains on, easiest first: `genome`
    /// alone when the curriculum is off.
    pub fn level_genomes(&self, genome: &TerrainGenome) -> Vec<TerrainGenome> {
        let levels = if self.enabled() { self.levels } else { 1 };
        (0..levels as usize)
            .map(|k| TerrainGenome {
                difficulty: self.level_difficulty(genome.difficulty, k),
                ..*genome
            })
            .collect()
    }
}

/// Weights of the reward terms. All but `fetch` are rates, multiplied by the
/// policy time step (as legged_gym does), so they do not depend on dt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardWeights {
    /// Bonus per fetched treat.
    pub fetch: f32,
    /// Per m/s of speed toward the treat.
    pub progress: f32,
    /// Per second alive.
    pub alive: f32,
    /// Penalty per (N·m)² summed over joints.
    pub torque: f32,
    /// Penalty per squared action change summed over joints.
    pub action_rate: f32,
    /// Penalty per squared horizontal component of projected gravity.
    pub orientation: f32,
    /// One-off penalty when an episode terminates (falls, leaves the map);
    /// not applied on the time limit.
    pub termination: f32,
    /// Penalty per second per `robot.penalised` link touching the ground.
    pub link_contact: f32,
    /// legged_gym's feet air time, per second of swing beyond 0.5 s,
    /// paid on each foot's touchdown (a shorter swing costs as much);
    /// off by default. legged_gym weighs it 1 on every terrain, to lift
    /// the feet clear of what they would stumble on.
    pub feet_air_time: f32,
}

impl Default for RewardWeights {
    fn default() -> Self {
        RewardWeights {
            fetch: 10.0,
            progress: 4.0,
            alive: 1.0,
            torque: 1e-4,
            action_rate: 0.01,
            orientation: 1.0,
            termination: 5.0,
            link_contact: 1.0,
            feet_air_time: 0.0,
        }
    }
}

/// Episode, curriculum, reward and termination.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    /// Episode length, s; reaching it is a truncation, not a termination.
    pub episode_s: f32,
    /// Terminate when the base tilts past this angle, degrees.
    pub max_tilt_deg: f32,
    /// Terminate when the frame of a link that is neither the base nor a
    /// foot (a knee, a hip) comes this close to the ground, m: a robot
    /// resting on its knees ends its episode. 0 turns it off.
    pub min_link_height: f32,
    /// Treat curriculum.
    pub curriculum: CurriculumConfig,
    /// Terrain-difficulty curriculum (off by default; left out of a
    /// serialised job when default).
    #[serde(skip_serializing_if = "TerrainLevelsConfig::is_default")]
    pub terrain_levels: TerrainLevelsConfig,
    /// Reward weights.
    pub reward: RewardWeights,
}

impl Default for TaskConfig {
    fn default() -> Self {
        TaskConfig {
            episode_s: 20.0,
            max_tilt_deg: 60.0,
            min_link_height: 0.05,
            curriculum: CurriculumConfig::default(),
            terrain_levels: TerrainLevelsConfig::default(),
            reward: RewardWeights::default(),
        }
    }
}

/// Observation shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObsConfig {
    /// Height-scan points along the base's forward axis.
    pub scan_nx: usize,
    /// Height-scan points along the base's left axis.
    pub scan_ny: usize,
    /// Scan grid spacing, m.
    pub scan_spacing: f32,
}

impl Default for ObsConfig {
    fn default() -> Self {
        ObsConfig {
            scan_nx: 11,
            scan_ny: 11,
            scan_spacing: 0.15,
        }
    }
}

/// The square map each env's terrain is generated on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapConfig {
    /// Side of the square map, m (centred on the spawn point).
    pub size: f32,
    /// Heightfield cell size, m.
    pub resolution: f32,
}

impl Default for MapConfig {
    fn default() -> Self {
        MapConfig {
            size: 24.0,
            resolution: 0.1,
        }
    }
}

/// A vectorised environment: B envs, each its own world, terrains assigned
/// round-robin from `terrains`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Number of envs B.
    pub num_envs: usize,
    /// Base seed; env i uses a stream derived from (seed, i).
    pub seed: u64,
    /// Terrain genomes, assigned to envs round-robin.
    pub terrains: Vec<TerrainGenome>,
    /// Physics stepping.
    pub physics: PhysicsConfig,
    /// The robot.
    pub robot: RobotConfig,
    /// The task.
    pub task: TaskConfig,
    /// Observation shape.
    pub obs: ObsConfig,
    /// Terrain map.
    pub map: MapConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            num_envs: 16,
            seed: 0,
            terrains: vec![TerrainGenome::new(TerrainKind::Flat, 0.0, 0)],
            physics: PhysicsConfig::default(),
            robot: RobotConfig::default(),
            task: TaskConfig::default(),
            obs: ObsConfig::default(),
            map: MapConfig::default(),
        }
    }
}

impl EnvConfig {
    /// Reads, parses and validates a TOML file. A relative `robot.urdf` is
    /// resolved against the file's folder.
    pub fn from_file(path: impl AsRef<Path>) -> Result<EnvConfig, ConfigError> {
        let path = path.as_ref();
        let mut cfg = EnvConfig::from_toml_str(&read_config_text(path)?, path)?;
        if let Some(urdf) = &mut cfg.robot.urdf {
            resolve_beside(path, urdf);
        }
        Ok(cfg)
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: impl AsRef<Path>) -> Result<EnvConfig, ConfigError> {
        let origin = origin.as_ref();
        let cfg: EnvConfig = parse_toml(text, origin)?;
        cfg.validate().map_err(|e| e.in_file(origin))?;
        Ok(cfg)
    }

    /// Checks every range and cross-field rule.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("num_envs", self.num_envs, 1, 65_536)?;
        if self.terrains.is_empty() {
            return Err(FieldError {
                field: "terrains".into(),
                message: "at least one terrain genome is needed".into(),
            });
        }
        for (i, t) in self.terrains.iter().enumerate() {
            t.validate(&format!("terrains[{i}]"))?;
        }
        let p = &self.physics;
        check_range("physics.dt", p.dt, 1e-4, 0.05)?;
        check_range("physics.decimation", p.decimation, 1, 100)?;
        check_range("physics.solver_iterations", p.solver_iterations, 1, 50)?;
        if let PgsIterations::Count(n) = p.pgs_iterations {
            check_range("physics.pgs_iterations", n, 1, 50)?;
        }
        check_range("physics.friction", p.friction, 0.0, 5.0)?;
        check_range(
            "physics.pups_per_world",
            p.pups_per_world,
            1,
            MAX_PUPS_PER_WORLD,
        )?;
        if !self.num_envs.is_multiple_of(p.pups_per_world as usize) {
            return Err(FieldError {
                field: "physics.pups_per_world".into(),
                message: format!(
                    "{} does not divide num_envs = {}: every world holds the same number of pups",
                    p.pups_per_world, self.num_envs
                ),
            });
        }
        let r = &self.robot;
        check_range("robot.kp", r.kp, 0.0, 1e4)?;
        check_range("robot.kd", r.kd, 0.0, 1e3)?;
        if r.pd_law == PdLaw::Explicit && p.joint_model != JointModel::Impulse {
            return Err(FieldError {
                field: "robot.pd_law".into(),
                message: "\"explicit\" needs physics.joint_model = \"impulse\" \
                          (a multibody joint is driven through its motor)"
                    .into(),
            });
        }
        check_range("robot.action_scale", r.action_scale, 0.0, 10.0)?;
        check_range("robot.action_clip", r.action_clip, 0.0, 1e3)?;
        check_range("robot.spawn_height", r.spawn_height, 0.01, 5.0)?;
        for (name, q) in &r.default_joint_pos {
            check_range(&format!("robot.default_joint_pos.{name}"), *q, -6.3, 6.3)?;
        }
        for (name, e) in &r.effort_limits {
            check_range(&format!("robot.effort_limits.{name}"), *e, 1e-3, 1e5)?;
        }
        for (name, v) in &r.velocity_limits {
            check_range(&format!("robot.velocity_limits.{name}"), *v, 1e-3, 1e4)?;
        }
        let t = &self.task;
        check_range("task.episode_s", t.episode_s, 0.1, 3600.0)?;
        check_range("task.max_tilt_deg", t.max_tilt_deg, 1.0, 180.0)?;
        check_range("task.min_link_height", t.min_link_height, 0.0, 1.0)?;
        let c = &t.curriculum;
        check_range("task.curriculum.d_min", c.d_min, 0.0, 1e3)?;
        check_range("task.curriculum.d_max", c.d_max, c.d_min, 1e3)?;
        check_range("task.curriculum.d_init", c.d_init, c.d_min, c.d_max)?;
        check_range("task.curriculum.delta", c.delta, 0.0, 1e3)?;
        check_range("task.curriculum.epsilon", c.epsilon, 0.01, 10.0)?;
        check_range("task.curriculum.cone_deg", c.cone_deg, 0.0, 360.0)?;
        let l = &t.terrain_levels;
        check_range("task.terrain_levels.levels", l.levels, 0, 100)?;
        if l.enabled() {
            check_range(
                "task.terrain_levels.promote_distance",
                l.promote_distance,
                c.d_min,
                c.d_max,
            )?;
            check_range(
                "task.terrain_levels.demote_distance",
                l.demote_distance,
                0.0,
                l.promote_distance,
            )?;
            check_range(
                "task.terrain_levels.max_init_level",
                l.max_init_level,
                0,
                l.levels - 1,
            )?;
        }
        let w = &t.reward;
        for (name, v) in [
            ("fetch", w.fetch),
            ("progress", w.progress),
            ("alive", w.alive),
            ("torque", w.torque),
            ("action_rate", w.action_rate),
            ("orientation", w.orientation),
            ("termination", w.termination),
            ("link_contact", w.link_contact),
            ("feet_air_time", w.feet_air_time),
        ] {
            check_range(&format!("task.reward.{name}"), v, -1e6, 1e6)?;
        }
        let o = &self.obs;
        check_range("obs.scan_nx", o.scan_nx, 0, 64)?;
        check_range("obs.scan_ny", o.scan_ny, 0, 64)?;
        check_range("obs.scan_spacing", o.scan_spacing, 0.01, 1.0)?;
        let m = &self.map;
        check_range("map.resolution", m.resolution, 0.02, 1.0)?;
        check_range("map.size", m.size, 4.0, 200.0)?;
        // The farthest treat must fit on the map with a margin.
        let needed = 2.0 * (c.d_max + 2.0);
        if m.size < needed {
            return Err(FieldError {
                field: "map.size".into(),
                message: format!(
                    "{} m cannot hold treats at task.curriculum.d_max = {} m; need at least {needed} m",
                    m.size, c.d_max
                ),
            });
        }
        let points = (m.size / m.resolution).round() as usize + 1;
        if points > 4001 {
            return Err(FieldError {
                field: "map.resolution".into(),
                message: format!(
                    "{} m cells on a {} m map make {points} points per side; at most 4001 are allowed",
                    m.resolution, m.size
                ),
            });
        }
        Ok(())
    }

    /// The observation layout of this config for a robot whose actuated
    /// joints are `joint_names`, in action order.
    pub fn obs_layout<S: AsRef<str>>(&self, joint_names: &[S]) -> ObsLayout {
        ObsLayout {
            num_joints: joint_names.len(),
            robot: crate::obs::robot_fingerprint(joint_names),
            scan_nx: self.obs.scan_nx,
            scan_ny: self.obs.scan_ny,
            scan_spacing_mm: (self.obs.scan_spacing * 1000.0).round() as u32,
        }
    }

    /// Policy time step, s.
    pub fn policy_dt(&self) -> f32 {
        self.physics.dt * self.physics.decimation as f32
    }

    /// Policy steps per episode.
    pub fn episode_steps(&self) -> u32 {
        (self.task.episode_s / self.policy_dt()).round().max(1.0) as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_is_valid_and_matches_the_design_numbers() {
        let c = EnvConfig::default();
        c.validate().unwrap();
        assert_eq!(c.physics.dt, 0.005);
        assert_eq!(c.physics.decimation, 4);
        assert_eq!(c.episode_steps(), 1000);
    }

    #[test]
    fn unknown_field_is_refused_with_file_and_key() {
        let e = EnvConfig::from_toml_str("[physics]\ndt = 0.005\nwarp = 9\n", "my.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("my.toml"), "{e}");
        assert!(e.contains("warp"), "{e}");
    }

    #[test]
    fn out_of_range_names_the_dotted_field() {
        let e =
            EnvConfig::from_toml_str("[task.curriculum]\nd_min = 2.0\nd_init = 1.0\n", "c.toml")
                .unwrap_err()
                .to_string();
        assert!(e.contains("c.toml"), "{e}");
        assert!(e.contains("task.curriculum.d_init"), "{e}");
        let e = EnvConfig::from_toml_str("[physics]\ndt = nan\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("physics.dt"), "{e}");
        let e = EnvConfig::from_toml_str(
            "[[terrains]]\nkind = \"rough\"\ndifficulty = 3.0\n",
            "c.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("terrains[0].difficulty"), "{e}");
    }

    #[test]
    fn terrain_levels_span_zero_to_the_genome_s_difficulty_and_bad_ones_are_named() {
        let stairs = TerrainGenome::new(TerrainKind::StairsUp, 0.5, 3);
        let off = TerrainLevelsConfig::default();
        assert!(!off.enabled());
        assert_eq!(off.level_genomes(&stairs), vec![stairs]);
        let on = TerrainLevelsConfig {
            levels: 5,
            ..TerrainLevelsConfig::default()
        };
        let levels = on.level_genomes(&stairs);
        let difficulties: Vec<f32> = levels.iter().map(|g| g.difficulty).collect();
        assert_eq!(difficulties, [0.0, 0.125, 0.25, 0.375, 0.5]);
        assert!(levels.iter().all(|g| g.kind == stairs.kind && g.seed == 3));
        let parse = |body: &str| {
            EnvConfig::from_toml_str(&format!("[task.terrain_levels]\n{body}"), "c.toml")
        };
        assert_eq!(
            parse("levels = 10\n").unwrap().task.terrain_levels.levels,
            10
        );
        let e = parse("levels = 10\npromote_distance = 9.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("task.terrain_levels.promote_distance"), "{e}");
        let e = parse("levels = 10\ndemote_distance = 4.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("task.terrain_levels.demote_distance"), "{e}");
        let e = parse("levels = 1000\n").unwrap_err().to_string();
        assert!(e.contains("task.terrain_levels.levels"), "{e}");
        let e = parse("levels = 10\nmax_init_level = 10\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("task.terrain_levels.max_init_level"), "{e}");
    }

    #[test]
    fn initial_levels_cover_zero_to_max_init_level_and_are_zero_when_off() {
        let spread = TerrainLevelsConfig {
            levels: 10,
            max_init_level: 4,
            ..TerrainLevelsConfig::default()
        };
        let seeds = (0..400u64).map(|i| i.wrapping_mul(0xd134_2543_de82_ef95) ^ 77);
        let mut seen = [0usize; 5];
        for seed in seeds.clone() {
            let level = spread.initial_level(seed);
            assert!(level <= 4, "level {level}");
            seen[level] += 1;
            assert_eq!(spread.initial_level(seed), level, "a pure function");
        }
        // Roughly uniform: 80 per level expected.
        assert!(seen.iter().all(|&n| (40..=120).contains(&n)), "{seen:?}");
        let from_zero = TerrainLevelsConfig {
            levels: 10,
            ..TerrainLevelsConfig::default()
        };
        let off = TerrainLevelsConfig {
            max_init_level: 4,
            ..TerrainLevelsConfig::default()
        };
        for seed in seeds {
            assert_eq!(from_zero.initial_level(seed), 0);
            assert_eq!(off.initial_level(seed), 0);
        }
    }

    #[test]
    fn a_default_terrain_levels_section_is_left_out_of_a_serialised_config() {
        // Workers built before terrain levels refuse the section as an
        // unknown field; a job that does not use levels must not carry it.
        let plain = toml::to_string(&EnvConfig::default()).unwrap();
        assert!(!plain.contains("terrain_levels"), "{plain}");
        let mut cfg = EnvConfig::default();
        cfg.task.terrain_levels.levels = 10;
        let text = toml::to_string(&cfg).unwrap();
        assert!(text.contains("[task.terrain_levels]"), "{text}");
        // Nor does a job with levels but every env starting at level 0
        // carry the newer `max_init_level`.
        assert!(!text.contains("max_init_level"), "{text}");
        let back = EnvConfig::from_toml_str(&text, "c.toml").unwrap();
        assert_eq!(back.task.terrain_levels, cfg.task.terrain_levels);
        cfg.task.terrain_levels.max_init_level = 3;
        let text = toml::to_string(&cfg).unwrap();
        let back = EnvConfig::from_toml_str(&text, "c.toml").unwrap();
        assert_eq!(back.task.terrain_levels.max_init_level, 3);
    }

    #[test]
    fn wrong_type_and_unknown_terrain_are_parse_errors() {
        let e = EnvConfig::from_toml_str("num_envs = \"many\"\n", "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("num_envs"), "{e}");
        let e = EnvConfig::from_toml_str(
            "[[terrains]]\nkind = \"lava\"\ndifficulty = 0.1\n",
            "c.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("lava"), "{e}");
    }

    #[test]
    fn pgs_iterations_is_a_count_or_auto_and_nothing_else() {
        let parse = |v: &str| {
            EnvConfig::from_toml_str(&format!("[physics]\npgs_iterations = {v}\n"), "c.toml")
        };
        assert_eq!(
            parse("\"auto\"").unwrap().physics.pgs_iterations,
            PgsIterations::Auto
        );
        assert_eq!(
            parse("16").unwrap().physics.pgs_iterations,
            PgsIterations::Count(16)
        );
        assert_eq!(
            EnvConfig::default().physics.pgs_iterations,
            PgsIterations::Auto
        );
        for (bad, says) in [
            ("\"fast\"", "fast"),
            ("-2", "positive"),
            ("0", "pgs_iterations"),
        ] {
            let e = parse(bad).unwrap_err().to_string();
            assert!(
                e.contains("pgs_iterations") && e.contains(says),
                "{bad}: {e}"
            );
        }
        // Both forms survive a round trip through TOML and JSON.
        for p in [PgsIterations::Auto, PgsIterations::Count(24)] {
            let mut cfg = EnvConfig::default();
            cfg.physics.pgs_iterations = p;
            let toml = toml::to_string(&cfg).unwrap();
            assert_eq!(EnvConfig::from_toml_str(&toml, "c.toml").unwrap(), cfg);
            let json = serde_json::to_string(&cfg).unwrap();
            assert_eq!(serde_json::from_str::<EnvConfig>(&json).unwrap(), cfg);
        }
    }

    #[test]
    fn missing_file_names_the_file() {
        let e = EnvConfig::from_file("/nonexistent/x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/x.toml"), "{e}");
    }

    #[test]
    fn relative_urdf_resolves_next_to_the_config() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("env.toml");
        std::fs::write(&path, "[robot]\nurdf = \"bot.urdf\"\n").unwrap();
        let c = EnvConfig::from_file(&path).unwrap();
        assert_eq!(c.robot.urdf.unwrap(), dir.path().join("bot.urdf"));
    }
}
