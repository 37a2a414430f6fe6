//! A sweep's report (`runs/<name>/report/`), read from the run's store and
//! the children's training logs: per family the Fig. 2 analogue (terrain
//! score, BC loss and reward against iteration, transitions shaded from
//! black = best to white = worst by final union score, pure BC purple,
//! pure RL blue), the Fig. 3 analogue (transition point against final
//! union score), a table of parents, best and median child and baselines,
//! and `summary.md`, which states whether each of the paper's claims holds
//! with the numbers behind it. The pedigree files of the evolution's report
//! are written beside them.
//!
//! | module | holds |
//! | --- | --- |
//! | this one | what a family's runs came to ([`FamilyResult`], [`collect`]) and [`write`] |
//! | `figures` | the Fig. 2 and Fig. 3 analogues, as PNG and as the CSV behind them |
//! | `tables` | the table of parents, children and baselines, and `summary.md` |

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use pedigree_learn::log::{column, Metrics};
use pedigree_proto::ScoreInterval;

use pedigree_evo::ids::{SpeciesId, TerrainId};
use pedigree_evo::records::JobState;
use pedigree_evo::sweep::{Arm, Named, SweepConfig, Variant};
use pedigree_runtime::blob::BlobStore;
use pedigree_runtime::snapshot::Snapshot;
use pedigree_runtime::store::Store;

use crate::claims::claims;
use crate::evolution as report;

mod figures;
mod tables;

pub use figures::{along_csv, fig2_csv, fig2_png, fig3_csv, fig3_png};
pub use tables::{summary, table, table_csv, TableRow};

/// One curve of a training log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Curve {
    /// Iterations completed.
    pub iteration: Vec<f64>,
    /// The envs' headline score (median curriculum distance over terrains).
    pub score: Vec<f64>,
    /// BC loss on the means (`loss/bc_mu`).
    pub bc_loss: Vec<f64>,
    /// Mean per-step reward.
    pub reward: Vec<f64>,
    /// `w_i`.
    pub bc_weight: Vec<f64>,
}

impl Curve {
    /// Parses a learner's `metrics.csv`; `what` names it in errors.
    pub fn parse(text: &str, what: &str) -> Result<Curve> {
        let m = Metrics::parse(text, what)?;
        Ok(Curve {
            iteration: m.require(column::ITERATION)?,
            score: m.require(column::SCORE)?,
            bc_loss: m.require(column::BC_MU_LOSS)?,
            reward: m.require(column::MEAN_STEP_REWARD)?,
            bc_weight: m.require(column::BC_WEIGHT)?,
        })
    }

    fn metric(&self, m: Metric) -> &[f64] {
        match m {
            Metric::Score => &self.score,
            Metric::BcLoss => &self.bc_loss,
            Metric::Reward => &self.reward,
        }
    }
}

/// A curve of the training log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Metric {
    /// The envs' headline score.
    Score,
    /// `loss/bc_mu`.
    BcLoss,
    /// Mean reward per step.
    Reward,
}

impl Metric {
    fn title(self) -> &'static str {
        match self {
            Metric::Score => "training curriculum's median d (m; the paper's curve, not d*)",
            Metric::BcLoss => "BC loss (means)",
            Metric::Reward => "reward per step",
        }
    }
}

/// Mean and spread of a value over seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stat {
    /// Mean of d\* over seeds.
    pub mean: f64,
    /// Sample standard deviation (0 for one seed).
    pub sd: f64,
    /// Seeds the mean is over.
    pub n: usize,
    /// The 95% interval of the mean over seeds, each seed one sample
    /// (Student's t over the seeds, never narrower than the ladders'
    /// own: [`ScoreInterval::over_seeds`]; for one seed, its own).
    pub interval: ScoreInterval,
}

impl Stat {
    fn of(xs: &[ScoreInterval]) -> Option<Stat> {
        let interval = ScoreInterval::over_seeds(xs)?;
        let n = xs.len();
        let mean = interval.d_star;
        let sd = if n > 1 {
            (xs.iter().map(|x| (x.d_star - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        Some(Stat {
            mean,
            sd,
            n,
            interval,
        })
    }

    /// `5.210 [4.60, 5.90]`, `≥ 20.000 [19.10, 20.00]` when censored, with
    /// `± sd` after the mean for several seeds.
    fn text(s: Option<Stat>) -> String {
        match s {
            Some(s) => {
                let sd = if s.n > 1 {
                    format!(" ± {:.3}", s.sd)
                } else {
                    String::new()
                };
                format!(
                    "{}{:.3}{sd} [{:.2}, {:.2}]",
                    s.interval.censored.prefix(),
                    s.mean,
                    s.interval.lo,
                    s.interval.hi
                )
            }
            None => "—".into(),
        }
    }
}

/// One arm of a family over its seeds.
#[derive(Debug, Clone)]
pub struct ArmResult {
    /// The arm.
    pub arm: Arm,
    /// Per seed: d\* on each family terrain (None = not scored).
    pub scores: Vec<Vec<Option<ScoreInterval>>>,
    /// Per seed: union score (mean over the family's terrains), when
    /// every terrain is scored.
    pub unions: Vec<ScoreInterval>,
    /// Per seed: training curve.
    pub curves: Vec<Curve>,
    /// Per seed with a union score: the union d\* at each checkpoint
    /// scored along the way and at the end, by env steps, oldest first
    /// (the efficiency claim).
    pub along: Vec<Vec<(u64, ScoreInterval)>>,
    /// Runs not done, with their state.
    pub missing: Vec<(String, String)>,
}

impl ArmResult {
    /// Union score over seeds.
    pub fn union(&self) -> Option<Stat> {
        Stat::of(&self.unions)
    }

    /// Score on terrain `t` over seeds.
    pub fn terrain(&self, t: usize) -> Option<Stat> {
        let xs: Vec<ScoreInterval> = self.scores.iter().filter_map(|s| s[t]).collect();
        Stat::of(&xs)
    }

    /// The lowest and highest seed's value of `m` at each iteration, cut
    /// to the shortest seed (the band Fig. 2 shades); empty below two seeds.
    pub(crate) fn seed_band(&self, m: Metric) -> Vec<(f64, f64, f64)> {
        if self.curves.len() < 2 {
            return Vec::new();
        }
        let len = self
            .curves
            .iter()
            .map(|c| c.iteration.len())
            .min()
            .unwrap_or(0);
        (0..len)
            .filter_map(|i| {
                let xs: Vec<f64> = self
                    .curves
                    .iter()
                    .map(|c| c.metric(m)[i])
                    .filter(|x| x.is_finite())
                    .collect();
                let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (xs.len() >= 2).then_some((self.curves[0].iteration[i], lo, hi))
            })
            .collect()
    }

    /// The mean curve over seeds of `m`, cut to the shortest seed.
    pub(crate) fn mean_curve(&self, m: Metric) -> Vec<(f64, f64)> {
        let Some(len) = self.curves.iter().map(|c| c.iteration.len()).min() else {
            return Vec::new();
        };
        (0..len)
            .filter_map(|i| {
                let xs: Vec<f64> = self
                    .curves
                    .iter()
                    .map(|c| c.metric(m)[i])
                    .filter(|x| x.is_finite())
                    .collect();
                (!xs.is_empty()).then(|| {
                    (
                        self.curves[0].iteration[i],
                        xs.iter().sum::<f64>() / xs.len() as f64,
                    )
                })
            })
            .collect()
    }
}

/// A parent's scores.
#[derive(Debug, Clone)]
pub struct ParentResult {
    /// Its run name.
    pub name: String,
    /// Its species name.
    pub species: Option<String>,
    /// d\* on each family terrain.
    pub scores: Vec<Option<ScoreInterval>>,
    /// Union score.
    pub union: Option<ScoreInterval>,
    /// d\* on its own niche (the mean over its niche terrains).
    pub own: Option<ScoreInterval>,
    /// Whether it mastered its own niche (d\* ≥ `report.master_threshold`
    /// on each niche terrain); `None` until scored.
    pub mastered: Option<bool>,
}

/// Everything a family's figures, table and claims are made of.
#[derive(Debug, Clone)]
pub struct FamilyResult {
    /// Family name.
    pub name: String,
    /// Terrain labels, in the union's order.
    pub terrains: Vec<String>,
    /// The two parents.
    pub parents: Vec<ParentResult>,
    /// Every arm.
    pub arms: Vec<ArmResult>,
}

impl FamilyResult {
    /// The BC→RL arms with a union score, best first (ties by label).
    pub fn ranked(&self) -> Vec<&ArmResult> {
        let mut v: Vec<&ArmResult> = self
            .arms
            .iter()
            .filter(|a| a.arm.variant == Variant::Transition && a.union().is_some())
            .collect();
        v.sort_by(|a, b| {
            let (x, y) = (a.union().unwrap().mean, b.union().unwrap().mean);
            y.total_cmp(&x).then_with(|| a.arm.label.cmp(&b.arm.label))
        });
        v
    }

    /// The first arm of variant `v`.
    pub(crate) fn arm(&self, v: Variant) -> Option<&ArmResult> {
        self.arms.iter().find(|a| a.arm.variant == v)
    }

    /// Rank of `label` among the transitions as a grey level: 0 = best
    /// (black) … 1 = worst (white).
    fn shade(&self, label: &str) -> Option<f64> {
        let r = self.ranked();
        let i = r.iter().position(|a| a.arm.label == label)?;
        Some(if r.len() > 1 {
            i as f64 / (r.len() - 1) as f64
        } else {
            0.0
        })
    }
}

/// Reads every family's results from the store and the training logs.
pub fn collect(run_dir: &Path, store: &Store, cfg: &SweepConfig) -> Result<Vec<FamilyResult>> {
    let snap = Snapshot::read(store)?;
    let blobs = BlobStore::open(run_dir.join("blobs"))?;
    let named = Named::new(&snap.jobs, &snap.species);
    let terrain_id = |g: &pedigree_proto::TerrainGenome| {
        snap.terrains.iter().find(|t| t.genome == *g).map(|t| t.id)
    };
    let parents = cfg.parents();
    let runs = cfg.runs();
    let mut out = Vec::new();
    for (f, fam) in cfg.families.iter().enumerate() {
        let genomes = cfg.family_terrains(f);
        let ids: Vec<Option<TerrainId>> = genomes.iter().map(terrain_id).collect();
        let scores_of = |species: SpeciesId| -> Vec<Option<ScoreInterval>> {
            ids.iter()
                .map(|t| t.and_then(|t| snap.scores.get(&(species, t)).map(|e| e.interval)))
                .collect()
        };
        let union = |s: &[Option<ScoreInterval>]| -> Option<ScoreInterval> {
            let xs: Option<Vec<ScoreInterval>> = s.iter().copied().collect();
            xs.and_then(|xs| ScoreInterval::mean_of(&xs))
        };
        let parent_results = (0..2)
            .map(|k| {
                let p = &parents[cfg.parent_of(f, k)];
                let sp = named.species(&p.name);
                let scores = sp.map(|s| scores_of(s.id)).unwrap_or(vec![None; ids.len()]);
                let niche: Vec<Option<ScoreInterval>> = genomes
                    .iter()
                    .zip(&scores)
                    .filter(|(g, _)| p.config.terrains.contains(g))
                    .map(|(_, s)| *s)
                    .collect();
                let threshold = cfg.report.master_threshold;
                ParentResult {
                    name: p.name.clone(),
                    species: sp.map(|s| s.name.clone()),
                    union: union(&scores),
                    own: union(&niche),
                    mastered: niche
                        .iter()
                        .map(|s| s.map(|s| s.d_star >= threshold))
                        .collect::<Option<Vec<bool>>>()
                        .map(|v| v.iter().all(|&m| m)),
                    scores,
                }
            })
            .collect();
        let mut arms: Vec<ArmResult> = Vec::new();
        for arm in cfg.arms() {
            let mut r = ArmResult {
                arm: arm.clone(),
                scores: Vec::new(),
                unions: Vec::new(),
                curves: Vec::new(),
                along: Vec::new(),
                missing: Vec::new(),
            };
            for run in runs
                .iter()
                .filter(|x| x.family == f && x.arm.label == arm.label)
            {
                let Some(s) = named.species(&run.name) else {
                    let state = match named.state(&run.name) {
                        None => "not started".to_string(),
                        Some(JobState::Failed) => "failed".to_string(),
                        Some(s) => format!("{s:?}").to_lowercase(),
                    };
                    r.missing.push((run.name.clone(), state));
                    continue;
                };
                let sc = scores_of(s.id);
                if let Some(u) = union(&sc) {
                    r.unions.push(u);
                    let mut points: Vec<(u64, ScoreInterval)> = s
                        .provenance
                        .along
                        .iter()
                        .filter_map(|p| {
                            let on: Option<Vec<ScoreInterval>> = ids
                                .iter()
                                .map(|t| {
                                    let t = (*t)?;
                                    p.scores.iter().find(|x| x.0 == t).map(|x| x.1)
                                })
                                .collect();
                            Some((p.env_steps, ScoreInterval::mean_of(&on?)?))
                        })
                        .collect();
                    points.push((s.provenance.env_steps, u));
                    r.along.push(points);
                }
                r.scores.push(sc);
                if let Some(log) = &s.provenance.log {
                    // An unreadable log costs its curve, not the report.
                    let what = format!("training log of {} (blob {log})", run.name);
                    let curve = blobs
                        .get(log)
                        .map_err(anyhow::Error::from)
                        .and_then(|bytes| Curve::parse(&String::from_utf8_lossy(&bytes), &what));
                    match curve {
                        Ok(c) => r.curves.push(c),
                        Err(e) => {
                            eprintln!("warning: {e:#}");
                            r.missing
                                .push((run.name.clone(), format!("{what} unreadable")));
                        }
                    }
                }
            }
            arms.push(r);
        }
        out.push(FamilyResult {
            name: fam.name.clone(),
            terrains: genomes
                .iter()
                .map(pedigree_proto::TerrainGenome::label)
                .collect(),
            parents: parent_results,
            arms,
        });
    }
    Ok(out)
}

/// Writes the sweep's report into `<run>/report/` and returns its path.
pub fn write(run_dir: &Path, store: &Store, cfg: &SweepConfig) -> Result<PathBuf> {
    let dir = report::write_files(run_dir, store, "pedigree.md")?;
    let families = collect(run_dir, store, cfg)?;
    let snap = Snapshot::read(store)?;
    let put = |name: &str, text: String| -> Result<()> {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| p.display().to_string())
    };
    for fam in &families {
        put(&format!("fig2_{}.csv", fam.name), fig2_csv(fam))?;
        put(&format!("fig3_{}.csv", fam.name), fig3_csv(fam))?;
        put(&format!("along_{}.csv", fam.name), along_csv(fam))?;
        put(
            &format!("table_{}.csv", fam.name),
            table_csv(fam, &table(fam)),
        )?;
        fig2_png(fam, &dir.join(format!("fig2_{}.png", fam.name)))?;
        fig3_png(fam, &dir.join(format!("fig3_{}.png", fam.name)))?;
    }
    put("summary.md", summary(cfg, &families, &snap, &dir))?;
    let mut by_family: BTreeMap<String, serde_json::Value> = BTreeMap::new();
    for fam in &families {
        by_family.insert(
            fam.name.clone(),
            serde_json::json!({
                "terrains": fam.terrains,
                "claims": claims(fam, &cfg.report)
                    .iter()
                    .map(|(v, t)| serde_json::json!({"verdict": format!("{v:?}"), "text": t}))
                    .collect::<Vec<_>>(),
            }),
        );
    }
    put("sweep.json", serde_json::to_string_pretty(&by_family)?)?;
    let mut figures = Vec::new();
    for fam in &families {
        figures.push((
            format!("fig2_{}.png", fam.name),
            format!("Fig. 2 analogue, family {}: terrain score, BC loss and reward against iteration (transitions black = best to white = worst, pure BC purple, pure RL blue)", fam.name),
        ));
        figures.push((
            format!("fig3_{}.png", fam.name),
            format!(
                "Fig. 3 analogue, family {}: the transition point against the final union score",
                fam.name
            ),
        ));
    }
    // Written again over the evolution's page: the sweep's comes first.
    crate::page::write(
        &dir,
        &snap,
        &crate::page::Index {
            title: format!("Sweep {}", snap.name),
            summaries: vec!["summary.md".into(), "pedigree.md".into()],
            figures,
        },
    )?;
    Ok(dir)
}

/// The sweep config a run folder's store was started with; `None` for an
/// evolution's store.
pub fn stored_config(run: &Path, store: &Store) -> Result<Option<SweepConfig>> {
    match store.meta("run_config")? {
        None => Ok(None),
        Some(text) => {
            SweepConfig::from_toml_str(&text, &pedigree_runtime::store::store_path(run)).map(Some)
        }
    }
}

/// Families and scores made up for the tests of this crate.
#[cfg(test)]
pub(crate) mod fixtures {
    use super::*;
    use pedigree_proto::{BlendSchedule, Censoring};

    /// A score `d ± half`, uncensored.
    pub fn s(d: f64, half: f64) -> ScoreInterval {
        ScoreInterval {
            d_star: d,
            lo: d - half,
            hi: d + half,
            censored: Censoring::None,
        }
    }

    /// An arm whose one terrain (and union) scores `union`.
    pub fn arm(
        label: &str,
        variant: Variant,
        schedule: BlendSchedule,
        union: ScoreInterval,
    ) -> ArmResult {
        ArmResult {
            arm: Arm {
                label: label.into(),
                variant,
                schedule,
            },
            scores: vec![vec![Some(union)]],
            unions: vec![union],
            curves: Vec::new(),
            along: vec![vec![(1000, union)]],
            missing: Vec::new(),
        }
    }

    /// A one-terrain family: parents at 3 and 4 m (±0.5), an early and a
    /// late transition, pure BC and pure RL with the given unions.
    pub fn family(early: ScoreInterval, late: ScoreInterval) -> FamilyResult {
        let parent = |name: &str, u: ScoreInterval| ParentResult {
            name: name.into(),
            species: None,
            scores: vec![Some(u)],
            union: Some(u),
            own: Some(u),
            mastered: Some(u.d_star >= 4.0),
        };
        FamilyResult {
            name: "f".into(),
            terrains: vec!["flat:0.00".into()],
            parents: vec![parent("p0", s(3.0, 0.5)), parent("p1", s(4.0, 0.5))],
            arms: vec![
                arm(
                    "exp-t5",
                    Variant::Transition,
                    BlendSchedule::Step { k: 5 },
                    early,
                ),
                arm(
                    "step-100",
                    Variant::Transition,
                    BlendSchedule::Step { k: 100 },
                    late,
                ),
                arm(
                    "bc",
                    Variant::PureBc,
                    BlendSchedule::Constant { weight: 1.0 },
                    s(2.0, 0.5),
                ),
                arm(
                    "rl",
                    Variant::PureRl,
                    BlendSchedule::Constant { weight: 0.0 },
                    s(2.5, 0.5),
                ),
            ],
        }
    }
}
