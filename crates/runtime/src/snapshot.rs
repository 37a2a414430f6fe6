//! What every view of a run shows, read from its store once: the species,
//! the pedigree's edges, the terrains, the score matrix and the jobs. The
//! report files (`pedigree-report`), `pedigree status` and `pedigree tree`
//! render it.

use std::fmt::Write as _;

use anyhow::Result;
use pedigree_proto::ScoreInterval;

use pedigree_evo::config::EvolveConfig;
use pedigree_evo::ids::{SpeciesId, TerrainId};
use pedigree_evo::records::{Edge, Job, JobState, ScoreMatrix, Species, Terrain, TerrainStatus};

use crate::store::Store;

/// Everything a report shows, read from the store once.
pub struct Snapshot {
    /// Every species, in id order.
    pub species: Vec<Species>,
    /// The pedigree's parent → child edges.
    pub edges: Vec<Edge>,
    /// Terrains (any status).
    pub terrains: Vec<Terrain>,
    /// Scores by (species, terrain).
    pub scores: ScoreMatrix,
    /// Every job, in queue order, with its state and lease.
    pub jobs: Vec<Job>,
    /// Event log.
    pub events: Vec<(f64, String)>,
    /// Run name.
    pub name: String,
    /// Whether the manager marked it complete.
    pub complete: bool,
    /// The run config's `pool.master_threshold` (m): a species whose d\*
    /// on a terrain reaches it has mastered that terrain. `None` when the
    /// store holds no readable config.
    pub master_threshold: Option<f64>,
}

impl Snapshot {
    /// Reads the store.
    pub fn read(store: &Store) -> Result<Snapshot> {
        Ok(Snapshot {
            species: store.species()?,
            edges: store.edges()?,
            terrains: store.terrains()?,
            scores: store
                .evaluations()?
                .into_iter()
                .map(|e| ((e.species, e.terrain), e))
                .collect(),
            jobs: store.jobs()?,
            events: store.events()?,
            name: store.meta("name")?.unwrap_or_default(),
            complete: store.meta("complete")?.is_some(),
            master_threshold: store
                .meta("config")?
                .and_then(|text| toml::from_str::<EvolveConfig>(&text).ok())
                .map(|cfg| cfg.pool.master_threshold),
        })
    }

    /// d\* on the terrains a species trained on (the mean over its niche,
    /// errors in quadrature); `None` until each is scored.
    pub fn own_interval(&self, species: &Species) -> Option<ScoreInterval> {
        let s: Option<Vec<ScoreInterval>> = species
            .niche
            .iter()
            .map(|t| self.scores.get(&(species.id, *t)).map(|e| e.interval))
            .collect();
        ScoreInterval::mean_of(&s?)
    }

    /// Whether a species mastered its own terrains: d\* at or above the
    /// run's `master_threshold` on each of them (the pool's rule).
    /// `None` when a niche terrain is unscored or the threshold unknown.
    pub fn mastered_own(&self, species: &Species, threshold: Option<f64>) -> Option<bool> {
        let threshold = threshold.or(self.master_threshold)?;
        species
            .niche
            .iter()
            .map(|t| {
                self.scores
                    .get(&(species.id, *t))
                    .map(|e| e.score >= threshold)
            })
            .collect::<Option<Vec<bool>>>()
            .map(|v| v.iter().all(|&m| m))
    }

    /// Terrains shown in the matrix: active ones, then archived.
    pub fn matrix_terrains(&self) -> Vec<&Terrain> {
        let mut v: Vec<&Terrain> = self
            .terrains
            .iter()
            .filter(|t| t.status == TerrainStatus::Active)
            .collect();
        v.extend(
            self.terrains
                .iter()
                .filter(|t| t.status == TerrainStatus::Archived),
        );
        v
    }

    /// Mean d\* over the active terrains (the union of the pool); `None`
    /// until every one is scored.
    pub fn union_score(&self, species: SpeciesId) -> Option<f64> {
        self.union_interval(species).map(|u| u.d_star)
    }

    /// The union's d\* with its interval (the terrains' independent errors
    /// in quadrature, [`ScoreInterval::mean_of`]); `None` until every active
    /// terrain is scored.
    pub fn union_interval(&self, species: SpeciesId) -> Option<ScoreInterval> {
        let s: Option<Vec<ScoreInterval>> = self
            .terrains
            .iter()
            .filter(|t| t.status == TerrainStatus::Active)
            .map(|t| self.scores.get(&(species, t.id)).map(|e| e.interval))
            .collect();
        ScoreInterval::mean_of(&s?)
    }

    /// The best species on each active terrain.
    pub fn best_per_terrain(&self) -> Vec<(&Terrain, Option<(SpeciesId, ScoreInterval)>)> {
        self.terrains
            .iter()
            .filter(|t| t.status == TerrainStatus::Active)
            .map(|t| {
                let best = pedigree_evo::selection::best_on(&self.species, &self.scores, t.id)
                    .map(|s| (s, self.scores[&(s, t.id)].interval));
                (t, best)
            })
            .collect()
    }

    /// `t<id>:<kind>:<difficulty>` of a terrain (its id alone if unknown).
    pub fn label(&self, terrain: TerrainId) -> String {
        self.terrains
            .iter()
            .find(|t| t.id == terrain)
            .map(|t| format!("t{}:{}", t.id, short(&t.genome)))
            .unwrap_or_else(|| format!("t{terrain}"))
    }

    /// The deepest generation.
    pub fn max_generation(&self) -> u32 {
        self.species.iter().map(|s| s.generation).max().unwrap_or(0)
    }
}

/// `kind:difficulty`, plus the knobs a mutant changed (noise in metres,
/// feature scale) so siblings are told apart.
pub fn short(g: &pedigree_proto::TerrainGenome) -> String {
    let mut s = g.label();
    if g.params.noise > 0.0005 {
        s += &format!(" n{:.3}", g.params.noise);
    }
    if (g.params.feature_scale - 1.0).abs() > 0.005 {
        s += &format!(" ×{:.2}", g.params.feature_scale);
    }
    s
}

/// `pedigree status`: a few lines on the run and its jobs.
pub fn status_text(snap: &Snapshot) -> String {
    let mut out = String::new();
    let count = |s: JobState| snap.jobs.iter().filter(|j| j.state == s).count();
    let _ = writeln!(
        out,
        "run {}: {} — {} species, generation {}, {} active terrains, ANNECS {}",
        snap.name,
        if snap.complete {
            "complete"
        } else {
            "running or stopped"
        },
        snap.species.len(),
        snap.max_generation(),
        snap.terrains
            .iter()
            .filter(|t| t.status == TerrainStatus::Active)
            .count(),
        snap.terrains.iter().filter(|t| t.admitted).count()
    );
    let _ = writeln!(
        out,
        "jobs: {} queued, {} leased, {} done, {} failed",
        count(JobState::Queued),
        count(JobState::Leased),
        count(JobState::Done),
        count(JobState::Failed)
    );
    for s in &snap.species {
        let union = snap.union_interval(s.id).map_or_else(
            || "not scored on every active terrain".into(),
            |u| u.to_string(),
        );
        let _ = writeln!(
            out,
            "  species {:<12} gen {}  union d* (m) {union}",
            s.name, s.generation
        );
    }
    for j in &snap.jobs {
        let detail = match (&j.lease, j.state) {
            (Some(l), JobState::Leased) => match &l.progress {
                Some(p) => format!(
                    "{} attempt {}: {} {}/{} it, {:.0} env steps/s",
                    l.worker, l.attempt, p.phase, p.iteration, p.iterations, p.steps_per_s
                ),
                None => format!("{} attempt {}: starting", l.worker, l.attempt),
            },
            (_, JobState::Failed) => j.failures.last().cloned().unwrap_or_default(),
            _ => String::new(),
        };
        let _ = writeln!(
            out,
            "  job {:>3} {:<10} {:<7} {}",
            j.id,
            j.spec.kind(),
            format!("{:?}", j.state).to_lowercase(),
            detail
        );
    }
    out
}
