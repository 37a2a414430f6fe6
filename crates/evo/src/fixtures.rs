//! Configs, terrains and scores made up for this crate's unit tests.

use pedigree_proto::{TerrainGenome, TerrainKind};

use crate::config::EvolveConfig;
use crate::ids::{SpeciesId as S, TerrainId as T};
use crate::records::{Evaluation, ScoreMatrix, Terrain, TerrainStatus};

/// A two-terrain evolution: flat and rough 0.5, mastery at 2 m, minimal
/// criterion [1, 3] m, at most 3 active terrains and 4 species.
pub fn cfg() -> EvolveConfig {
    EvolveConfig::from_toml_str(
        r#"
name = "t"
[pool]
master_threshold = 2.0
mc_low = 1.0
mc_high = 3.0
max_active = 3
[[pool.terrains]]
kind = "flat"
difficulty = 0.0
[[pool.terrains]]
kind = "rough"
difficulty = 0.5
[limits]
max_species = 4
max_mutations = 1
max_generations = 1
[specialist]
schedule = { kind = "constant", weight = 0.0 }
budget = { iterations = 3 }
[child]
schedule = { kind = "exp", lambda = 0.9 }
budget = { iterations = 3 }
"#,
        std::path::Path::new("t.toml"),
    )
    .unwrap()
}

/// A terrain of generation 0, not admitted, with no parent.
pub fn terrain(id: i64, kind: TerrainKind, d: f32, status: TerrainStatus) -> Terrain {
    Terrain {
        id: T(id),
        genome: TerrainGenome::new(kind, d, 0),
        parent: None,
        status,
        generation: 0,
        novelty: None,
        admitted: false,
        mutated: false,
        created_at: 0.0,
    }
}

/// Scores `(species, terrain, d*)`, exact.
pub fn scores(rows: &[(i64, i64, f64)]) -> ScoreMatrix {
    rows.iter()
        .map(|&(s, t, score)| {
            (
                (S(s), T(t)),
                Evaluation::new(S(s), T(t), pedigree_proto::ScoreInterval::exact(score)),
            )
        })
        .collect()
}
