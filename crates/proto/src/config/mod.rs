//! The environment config: one TOML file, typed, with unknown fields refused
//! and every range checked. Errors name the file and the dotted field.
//!
//! Every section has defaults, so `EnvConfig::default()` is the embedded
//! default and a file only states what it changes. One file a section
//! (`physics`, `robot`, `task`, re-exported here); the observation, the
//! map and the env itself here.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{
    check_range, parse_toml, read_config_text, resolve_beside, ConfigError, FieldError,
};
use crate::obs::ObsLayout;
use crate::terrain::{TerrainGenome, TerrainKind};

mod physics;
mod robot;
mod task;

pub use physics::{
    JointModel, MeshCollision, PdLaw, PgsIterations, PhysicsConfig, MAX_PUPS_PER_WORLD,
};
pub use robot::RobotConfig;
pub use task::{CurriculumConfig, TaskConfig, TerrainLevelsConfig};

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
        if p.motors_apart && (r.pd_law != PdLaw::Implicit || p.joint_model != JointModel::Impulse) {
            return Err(FieldError {
                field: "physics.motors_apart".into(),
                message: "needs robot.pd_law = \"implicit\" and physics.joint_model = \"impulse\" \
                          (the explicit law has no motor to move, and a multibody joint's \
                          motor belongs to its link)"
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
        for term in crate::reward::RewardTerm::ALL {
            check_range(
                &format!("task.reward.{}", term.name()),
                t.reward.get(term),
                -1e6,
                1e6,
            )?;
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
