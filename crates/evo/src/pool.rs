//! The co-evolving terrain pool's rules (POET's, as PG-1 uses them): a
//! candidate terrain is admitted when some species scores within the
//! minimal criterion on it, the most novel such candidate first; the pool
//! keeps at most `max_active` terrains; ANNECS counts what was admitted.

use pedigree_proto::TerrainGenome;

use crate::config::EvolveConfig;
use crate::ids::TerrainId;
use crate::records::{ScoreMatrix, Terrain, TerrainStatus};

/// Novelty of `genome`: mean genome distance to its `k` nearest
/// neighbours among `others` (POET's novelty over the pool and archive).
pub fn novelty(genome: &TerrainGenome, others: &[TerrainGenome], k: usize) -> f64 {
    let mut d: Vec<f64> = others.iter().map(|o| genome.distance(o) as f64).collect();
    if d.is_empty() {
        return 0.0;
    }
    d.sort_by(|a, b| a.total_cmp(b));
    let k = k.clamp(1, d.len());
    d[..k].iter().sum::<f64>() / k as f64
}

/// The verdict of a mutation round.
#[derive(Debug, Clone, PartialEq)]
pub struct Admission {
    /// The admitted candidate and its novelty, if any passed.
    pub admit: Option<(TerrainId, f64)>,
    /// Candidates that passed the minimal criterion.
    pub passed: Vec<TerrainId>,
    /// Active terrains to archive so the pool stays within its cap.
    pub archive: Vec<TerrainId>,
}

/// Applies the minimal criterion (some species scores within
/// [`mc_low`, `mc_high`] on the candidate) and ranks the survivors by
/// novelty against every non-candidate terrain (active, archived,
/// rejected ones excluded).
pub fn admit(
    cfg: &EvolveConfig,
    terrains: &[Terrain],
    candidates: &[TerrainId],
    scores: &ScoreMatrix,
) -> Admission {
    let pool: Vec<TerrainGenome> = terrains
        .iter()
        .filter(|t| matches!(t.status, TerrainStatus::Active | TerrainStatus::Archived))
        .map(|t| t.genome)
        .collect();
    let mut passed = Vec::new();
    let mut admit: Option<(TerrainId, f64)> = None;
    for &c in candidates {
        let Some(t) = terrains.iter().find(|t| t.id == c) else {
            continue;
        };
        let mc = scores
            .values()
            .any(|e| e.terrain == c && e.score >= cfg.pool.mc_low && e.score <= cfg.pool.mc_high);
        if !mc {
            continue;
        }
        passed.push(c);
        let n = novelty(&t.genome, &pool, cfg.pool.novelty_k);
        if admit.is_none_or(|(_, best)| n > best) {
            admit = Some((c, n));
        }
    }
    let mut archive = Vec::new();
    if admit.is_some() {
        let mut active: Vec<&Terrain> = terrains
            .iter()
            .filter(|t| t.status == TerrainStatus::Active)
            .collect();
        active.sort_by_key(|t| t.id);
        let over = (active.len() + 1).saturating_sub(cfg.pool.max_active);
        archive = active.iter().take(over).map(|t| t.id).collect();
    }
    Admission {
        admit,
        passed,
        archive,
    }
}

/// ANNECS per generation: admitted terrains (those that passed the minimal
/// criterion) created at or before each generation, cumulative.
pub fn annecs(terrains: &[Terrain], max_generation: u32) -> Vec<(u32, usize)> {
    (0..=max_generation)
        .map(|g| {
            (
                g,
                terrains
                    .iter()
                    .filter(|t| t.admitted && t.generation <= g)
                    .count(),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{cfg, scores, terrain};
    use crate::ids::TerrainId as T;
    use pedigree_proto::TerrainKind;

    #[test]
    fn admission_needs_the_minimal_criterion_and_prefers_novelty() {
        let c = cfg();
        let ts = vec![
            terrain(1, TerrainKind::Flat, 0.0, TerrainStatus::Active),
            terrain(2, TerrainKind::Rough, 0.5, TerrainStatus::Active),
            terrain(3, TerrainKind::Rough, 0.6, TerrainStatus::Active),
            // Candidates: too hard, trivial, near the pool, far from it.
            terrain(4, TerrainKind::Rough, 0.9, TerrainStatus::Candidate),
            terrain(5, TerrainKind::Flat, 0.1, TerrainStatus::Candidate),
            terrain(6, TerrainKind::Rough, 0.55, TerrainStatus::Candidate),
            terrain(7, TerrainKind::StairsUp, 0.3, TerrainStatus::Candidate),
        ];
        let s = scores(&[
            (1, 4, 0.5),
            (1, 5, 3.5),
            (1, 6, 1.5),
            (1, 7, 1.1),
            (2, 7, 0.5),
        ]);
        let v = admit(&c, &ts, &[T(4), T(5), T(6), T(7)], &s);
        assert_eq!(v.passed, vec![T(6), T(7)]);
        assert_eq!(v.admit.map(|a| a.0), Some(T(7)));
        // Pool cap 3: the oldest active terrain goes to the archive.
        assert_eq!(v.archive, vec![T(1)]);
        let none = admit(&c, &ts, &[T(4), T(5)], &s);
        assert_eq!(none.admit, None);
        assert!(none.archive.is_empty());
    }

    #[test]
    fn annecs_counts_admitted_terrains_by_generation() {
        let mut a = terrain(3, TerrainKind::Flat, 0.2, TerrainStatus::Active);
        a.admitted = true;
        let mut b = terrain(4, TerrainKind::Flat, 0.4, TerrainStatus::Archived);
        b.admitted = true;
        b.generation = 2;
        let c = terrain(5, TerrainKind::Flat, 0.6, TerrainStatus::Rejected);
        assert_eq!(annecs(&[a, b, c], 2), vec![(0, 1), (1, 1), (2, 2)]);
    }

    #[test]
    fn novelty_is_the_mean_distance_to_the_nearest() {
        let g = TerrainGenome::new(TerrainKind::Flat, 0.0, 0);
        let others = [
            TerrainGenome::new(TerrainKind::Flat, 0.5, 0),
            TerrainGenome::new(TerrainKind::Flat, 0.1, 0),
            TerrainGenome::new(TerrainKind::Rough, 0.0, 0),
        ];
        assert!((novelty(&g, &others, 2) - 0.3).abs() < 1e-6);
        assert_eq!(novelty(&g, &[], 3), 0.0);
    }
}
