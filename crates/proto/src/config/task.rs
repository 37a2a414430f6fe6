//! The task (`[task]`): the treat curriculum, terrain levels, the episode,
//! rewards and termination.

use serde::{Deserialize, Serialize};

use crate::reward::RewardWeights;
use crate::terrain::TerrainGenome;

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
