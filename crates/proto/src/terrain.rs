//! The terrain genome: what a terrain is, as data that can be stored, sent,
//! mutated and compared. The simulator turns a genome into a heightfield.

use std::fmt;
use std::str::FromStr;

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{check_range, ConfigError, FieldError};

/// The terrain types. "Up"/"down" variants are pyramids around the spawn
/// platform, as in legged_gym, so every heading meets the same feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerrainKind {
    /// A plane.
    Flat,
    /// A pyramid rising away from the spawn point.
    SlopeUp,
    /// A pit sinking away from the spawn point.
    SlopeDown,
    /// Pyramid stairs rising away from the spawn point.
    StairsUp,
    /// Pyramid stairs descending away from the spawn point.
    StairsDown,
    /// Uniform random bumps.
    Rough,
    /// Random rectangular blocks and holes.
    Obstacles,
    /// Square stones separated by gaps over a pit.
    SteppingStones,
}

impl TerrainKind {
    /// Every kind, in a fixed order (also the order of their numeric ids).
    pub const ALL: [TerrainKind; 8] = [
        TerrainKind::Flat,
        TerrainKind::SlopeUp,
        TerrainKind::SlopeDown,
        TerrainKind::StairsUp,
        TerrainKind::StairsDown,
        TerrainKind::Rough,
        TerrainKind::Obstacles,
        TerrainKind::SteppingStones,
    ];

    /// The snake_case name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            TerrainKind::Flat => "flat",
            TerrainKind::SlopeUp => "slope_up",
            TerrainKind::SlopeDown => "slope_down",
            TerrainKind::StairsUp => "stairs_up",
            TerrainKind::StairsDown => "stairs_down",
            TerrainKind::Rough => "rough",
            TerrainKind::Obstacles => "obstacles",
            TerrainKind::SteppingStones => "stepping_stones",
        }
    }
}

impl FromStr for TerrainKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        TerrainKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = TerrainKind::ALL.iter().map(|k| k.name()).collect();
                format!(
                    "unknown terrain type `{s}`; expected one of {}",
                    names.join(", ")
                )
            })
    }
}

/// Continuous knobs beside the difficulty, each with bounds that `mutate`
/// respects.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerrainParams {
    /// Extra uniform noise added on top of any terrain, metres (0..=0.05).
    pub noise: f32,
    /// Multiplies the horizontal size of features: stair width, block and
    /// stone size (0.5..=2.0).
    pub feature_scale: f32,
}

impl TerrainParams {
    /// Bounds of `noise`, metres.
    pub const NOISE_RANGE: (f32, f32) = (0.0, 0.05);
    /// Bounds of `feature_scale`.
    pub const FEATURE_SCALE_RANGE: (f32, f32) = (0.5, 2.0);
}

impl Default for TerrainParams {
    fn default() -> Self {
        TerrainParams {
            noise: 0.0,
            feature_scale: 1.0,
        }
    }
}

/// Which way [`TerrainGenome::mutate`] moves a terrain's difficulty.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MutationDirection {
    /// Up or down (POET's symmetric perturbation): the pool grows, but an
    /// admitted mutant is as often easier than its parent as harder.
    #[default]
    Either,
    /// Only up, so every admitted mutant is harder than the mastered
    /// terrain it came from and the pool's frontier moves outward.
    Harder,
}

/// A terrain genome: (type, difficulty, seed, parameters). The same genome
/// always generates the same heightfield.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainGenome {
    /// The terrain type.
    pub kind: TerrainKind,
    /// Difficulty in [0, 1]; scales heights, slopes and gaps.
    pub difficulty: f32,
    /// Seed of the random parts (bumps, block placement).
    #[serde(default)]
    pub seed: u64,
    /// Further knobs.
    #[serde(default)]
    pub params: TerrainParams,
}

impl TerrainGenome {
    /// The largest seed: TOML's integers are `i64`, and every genome is
    /// written into a job or env file (a larger seed made the file
    /// unwritable and the mutation round that needed it fail).
    pub const MAX_SEED: u64 = i64::MAX as u64;

    /// A genome with default parameters.
    pub fn new(kind: TerrainKind, difficulty: f32, seed: u64) -> Self {
        TerrainGenome {
            kind,
            difficulty,
            seed,
            params: TerrainParams::default(),
        }
    }

    /// Checks every field's range; `path` prefixes the field names.
    pub fn validate(&self, path: &str) -> Result<(), FieldError> {
        check_range(&format!("{path}.difficulty"), self.difficulty, 0.0, 1.0)?;
        check_range(
            &format!("{path}.seed"),
            self.seed,
            0,
            TerrainGenome::MAX_SEED,
        )?;
        let (lo, hi) = TerrainParams::NOISE_RANGE;
        check_range(&format!("{path}.params.noise"), self.params.noise, lo, hi)?;
        let (lo, hi) = TerrainParams::FEATURE_SCALE_RANGE;
        check_range(
            &format!("{path}.params.feature_scale"),
            self.params.feature_scale,
            lo,
            hi,
        )
    }

    /// A nearby genome. [`MutationDirection::Either`]: same type, difficulty
    /// moved by at most ±`step`. [`MutationDirection::Harder`]: difficulty
    /// raised by `step/2..=step` (capped at 1); a flat terrain, whose
    /// difficulty shapes nothing, becomes another type at that difficulty.
    /// Either way the knobs are nudged within their bounds and the seed is
    /// fresh half of the time. Always valid.
    pub fn mutate<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        step: f32,
        direction: MutationDirection,
    ) -> TerrainGenome {
        let step = step.clamp(0.0, 1.0);
        let mut child = *self;
        match direction {
            MutationDirection::Either => {
                child.difficulty =
                    (self.difficulty + rng.random_range(-step..=step)).clamp(0.0, 1.0);
            }
            MutationDirection::Harder if self.kind == TerrainKind::Flat => {
                // ALL starts with Flat: the others are the rest.
                let others = &TerrainKind::ALL[1..];
                child.kind = others[rng.random_range(0..others.len())];
                child.difficulty = rng.random_range(0.5 * step..=step);
            }
            MutationDirection::Harder => {
                child.difficulty =
                    (self.difficulty + rng.random_range(0.5 * step..=step)).clamp(0.0, 1.0);
            }
        }
        let (lo, hi) = TerrainParams::NOISE_RANGE;
        child.params.noise = (self.params.noise + rng.random_range(-0.01..=0.01_f32)).clamp(lo, hi);
        let (lo, hi) = TerrainParams::FEATURE_SCALE_RANGE;
        child.params.feature_scale =
            (self.params.feature_scale * rng.random_range(0.85..=1.15_f32)).clamp(lo, hi);
        if rng.random_bool(0.5) {
            child.seed = rng.random_range(0..=TerrainGenome::MAX_SEED);
        }
        child
    }

    /// A distance in genome space for novelty ranking: 1 between different
    /// types, plus the difficulty gap and the knobs' normalised gaps. The seed
    /// does not count: it changes the instance, not the challenge.
    pub fn distance(&self, other: &TerrainGenome) -> f32 {
        let kind = if self.kind == other.kind { 0.0 } else { 1.0 };
        let (nlo, nhi) = TerrainParams::NOISE_RANGE;
        let noise = (self.params.noise - other.params.noise).abs() / (nhi - nlo);
        let (flo, fhi) = TerrainParams::FEATURE_SCALE_RANGE;
        let feature = (self.params.feature_scale.ln() - other.params.feature_scale.ln()).abs()
            / (fhi.ln() - flo.ln());
        kind + (self.difficulty - other.difficulty).abs() + 0.25 * noise + 0.25 * feature
    }

    /// `kind:difficulty` with two decimals, e.g. `stairs_up:0.50`: how a
    /// terrain is named in metrics (`terrain/<label>/median_d`), tables and
    /// `--terrain` filters.
    pub fn label(&self) -> String {
        format!("{}:{:.2}", self.kind.name(), self.difficulty)
    }
}

/// `kind:difficulty[:seed]`, e.g. `stairs_up:0.5:7`.
impl fmt::Display for TerrainGenome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.kind.name(), self.difficulty, self.seed)
    }
}

impl FromStr for TerrainGenome {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let fail = |message: String| ConfigError::Genome {
            input: s.to_string(),
            message,
        };
        let mut parts = s.split(':');
        let kind: TerrainKind = parts.next().unwrap_or_default().parse().map_err(&fail)?;
        let difficulty = match parts.next() {
            None => 0.5,
            Some(d) => d
                .parse::<f32>()
                .map_err(|_| fail(format!("difficulty `{d}` is not a number")))?,
        };
        let seed = match parts.next() {
            None => 0,
            Some(x) => x
                .parse::<u64>()
                .map_err(|_| fail(format!("seed `{x}` is not an unsigned integer")))?,
        };
        if parts.next().is_some() {
            return Err(fail("expected kind:difficulty[:seed]".to_string()));
        }
        let genome = TerrainGenome::new(kind, difficulty, seed);
        genome
            .validate("genome")
            .map_err(|e| fail(format!("{}: {}", e.field, e.message)))?;
        Ok(genome)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn genome_string_round_trips() {
        let g: TerrainGenome = "stairs_up:0.5:7".parse().unwrap();
        assert_eq!(g, TerrainGenome::new(TerrainKind::StairsUp, 0.5, 7));
        assert_eq!(g.to_string().parse::<TerrainGenome>().unwrap(), g);
    }

    #[test]
    fn bad_genome_strings_say_what_is_wrong() {
        let e = "lava:0.5".parse::<TerrainGenome>().unwrap_err().to_string();
        assert!(e.contains("unknown terrain type `lava`"), "{e}");
        let e = "rough:1.5"
            .parse::<TerrainGenome>()
            .unwrap_err()
            .to_string();
        assert!(e.contains("difficulty") && e.contains("outside"), "{e}");
        let e = "rough:x".parse::<TerrainGenome>().unwrap_err().to_string();
        assert!(e.contains("not a number"), "{e}");
        // A seed TOML cannot hold.
        let e = format!("rough:0.5:{}", TerrainGenome::MAX_SEED + 1)
            .parse::<TerrainGenome>()
            .unwrap_err()
            .to_string();
        assert!(e.contains("genome.seed") && e.contains("outside"), "{e}");
        assert!(format!("rough:0.5:{}", TerrainGenome::MAX_SEED)
            .parse::<TerrainGenome>()
            .is_ok());
    }

    #[test]
    fn mutation_stays_in_bounds_and_near() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut g = TerrainGenome::new(TerrainKind::Rough, 0.95, 3);
        for _ in 0..1000 {
            let child = g.mutate(&mut rng, 0.1, MutationDirection::Either);
            child.validate("child").unwrap();
            // Every mutant can be written into a job file and read back.
            let text = toml::to_string(&child).unwrap();
            assert_eq!(toml::from_str::<TerrainGenome>(&text).unwrap(), child);
            assert_eq!(child.kind, g.kind);
            assert!((child.difficulty - g.difficulty).abs() <= 0.1 + 1e-6);
            g = child;
        }
    }

    #[test]
    fn harder_mutants_are_harder_and_flat_becomes_another_kind() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        let rough = TerrainGenome::new(TerrainKind::Rough, 0.5, 3);
        let flat = TerrainGenome::new(TerrainKind::Flat, 0.0, 3);
        let mut kinds = std::collections::BTreeSet::new();
        for _ in 0..500 {
            let child = rough.mutate(&mut rng, 0.2, MutationDirection::Harder);
            child.validate("child").unwrap();
            assert_eq!(child.kind, TerrainKind::Rough);
            assert!(
                (0.6 - 1e-6..=0.7 + 1e-6).contains(&child.difficulty),
                "{child}"
            );
            let top = TerrainGenome::new(TerrainKind::StairsUp, 0.95, 1).mutate(
                &mut rng,
                0.2,
                MutationDirection::Harder,
            );
            assert_eq!(top.difficulty, 1.0, "capped at 1");
            let from_flat = flat.mutate(&mut rng, 0.2, MutationDirection::Harder);
            from_flat.validate("from_flat").unwrap();
            assert_ne!(from_flat.kind, TerrainKind::Flat);
            assert!((0.1 - 1e-6..=0.2 + 1e-6).contains(&from_flat.difficulty));
            kinds.insert(from_flat.kind);
        }
        assert_eq!(kinds.len(), TerrainKind::ALL.len() - 1, "every other kind");
    }

    #[test]
    fn mutation_direction_reads_from_toml() {
        #[derive(Deserialize)]
        struct Pool {
            mutation_direction: MutationDirection,
        }
        let p: Pool = toml::from_str("mutation_direction = \"harder\"").unwrap();
        assert_eq!(p.mutation_direction, MutationDirection::Harder);
        let e = toml::from_str::<Pool>("mutation_direction = \"up\"")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("either") && e.contains("harder"), "{e}");
    }

    #[test]
    fn distance_is_a_symmetric_premetric() {
        let a = TerrainGenome::new(TerrainKind::Flat, 0.2, 1);
        let b = TerrainGenome::new(TerrainKind::Rough, 0.7, 2);
        assert_eq!(a.distance(&a), 0.0);
        assert_eq!(a.distance(&b), b.distance(&a));
        assert!((a.distance(&b) - 1.5).abs() < 1e-6);
        let c = TerrainGenome::new(TerrainKind::Flat, 0.2, 99);
        assert_eq!(a.distance(&c), 0.0, "the seed is not part of the distance");
    }

    #[test]
    fn genome_serialises_with_serde() {
        let g = TerrainGenome::new(TerrainKind::SteppingStones, 0.3, 11);
        let text = toml::to_string(&g).unwrap();
        assert_eq!(toml::from_str::<TerrainGenome>(&text).unwrap(), g);
    }
}
