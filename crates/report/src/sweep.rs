//! A sweep's report (`runs/<name>/report/`), read from the run's store and
//! the children's training logs: per family the Fig. 2 analogue (terrain
//! score, BC loss and reward against iteration, transitions shaded from
//! black = best to white = worst by final union score, pure BC purple,
//! pure RL blue), the Fig. 3 analogue (transition point against final
//! union score), a table of parents, best and median child and baselines,
//! and `summary.md`, which states whether each of the paper's claims holds
//! with the numbers behind it. The pedigree files of the evolution's report
//! are written beside them.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context, Result};
use plotters::prelude::*;

use pedigree_learn::log::{column, Metrics};
use pedigree_proto::{Censoring, ScoreInterval};

use pedigree_evo::ids::{SpeciesId, TerrainId};
use pedigree_evo::records::JobState;
use pedigree_evo::sweep::{Arm, Named, SweepConfig, Variant};
use pedigree_runtime::blob::BlobStore;
use pedigree_runtime::snapshot::Snapshot;
use pedigree_runtime::store::Store;

use crate::claims::claims;
use crate::evolution as report;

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
    /// Seeds.
    pub n: usize,
    /// The interval of the mean over seeds (errors in quadrature, see
    /// [`ScoreInterval::mean_of`]; for one seed, its own).
    pub interval: ScoreInterval,
}

impl Stat {
    fn of(xs: &[ScoreInterval]) -> Option<Stat> {
        let interval = ScoreInterval::mean_of(xs)?;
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
                ParentResult {
                    name: p.name.clone(),
                    species: sp.map(|s| s.name.clone()),
                    union: union(&scores),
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
                .map(|g| format!("{}:{:.2}", g.kind.name(), g.difficulty))
                .collect(),
            parents: parent_results,
            arms,
        });
    }
    Ok(out)
}

fn rank_colour(shade: f64) -> RGBColor {
    let v = (shade.clamp(0.0, 1.0) * 255.0).round() as u8;
    RGBColor(v, v, v)
}

const PURE_BC: RGBColor = RGBColor(140, 30, 180);
const PURE_RL: RGBColor = RGBColor(20, 70, 230);
const PURE_RL_PARENT: RGBColor = RGBColor(60, 170, 255);
const PARENT_COLOURS: [RGBColor; 2] = [RGBColor(20, 120, 50), RGBColor(120, 200, 60)];
/// Mid grey, so both black (best) and white (worst) curves show.
const PANEL: RGBColor = RGBColor(168, 174, 184);

fn arm_colour(fam: &FamilyResult, a: &ArmResult) -> RGBColor {
    match a.arm.variant {
        Variant::Transition => rank_colour(fam.shade(&a.arm.label).unwrap_or(0.5)),
        Variant::PureBc => PURE_BC,
        Variant::PureRl => PURE_RL,
        Variant::PureRlFrom(_) => PURE_RL_PARENT,
    }
}

/// A centred moving average over `w` points either side.
fn smooth(points: &[(f64, f64)], w: usize) -> Vec<(f64, f64)> {
    (0..points.len())
        .map(|i| {
            let lo = i.saturating_sub(w);
            let hi = (i + w + 1).min(points.len());
            let ys = &points[lo..hi];
            (
                points[i].0,
                ys.iter().map(|p| p.1).sum::<f64>() / ys.len() as f64,
            )
        })
        .collect()
}

fn range_of(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad, hi + pad)
}

/// Draws order: worst transition first so the best lies on top; baselines last.
fn draw_order(fam: &FamilyResult) -> Vec<&ArmResult> {
    let mut v: Vec<&ArmResult> = fam.arms.iter().filter(|a| !a.curves.is_empty()).collect();
    v.sort_by(|a, b| {
        let key = |x: &ArmResult| match x.arm.variant {
            Variant::Transition => -fam.shade(&x.arm.label).unwrap_or(0.5),
            _ => 1.0,
        };
        key(a).total_cmp(&key(b))
    });
    v
}

/// The Fig. 2 analogue: three panels against iteration.
pub fn fig2_png(fam: &FamilyResult, path: &Path) -> Result<()> {
    report::register_font();
    let err = |e: String| anyhow!("{}: {e}", path.display());
    let root = BitMapBackend::new(path, (1500, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let (top, bottom) = root.split_vertically(470);
    let panels = top.split_evenly((1, 3));
    let max_it = fam
        .arms
        .iter()
        .flat_map(|a| a.curves.iter())
        .filter_map(|c| c.iteration.last().copied())
        .fold(1.0f64, f64::max);
    for (panel, m) in panels
        .iter()
        .zip([Metric::Score, Metric::BcLoss, Metric::Reward])
    {
        let curves: Vec<(&ArmResult, Vec<(f64, f64)>)> = draw_order(fam)
            .into_iter()
            .map(|a| {
                let c = a.mean_curve(m);
                let w = (c.len() / 60).max(1);
                (a, smooth(&c, w))
            })
            .collect();
        let (lo, hi) = range_of(curves.iter().flat_map(|(_, c)| c.iter().map(|p| p.1)));
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{} — {}", fam.name, m.title()), ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(34)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..max_it, lo..hi)
            .map_err(|e| err(e.to_string()))?;
        chart
            .plotting_area()
            .fill(&PANEL)
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("iteration")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .light_line_style(PANEL.mix(0.0))
            .bold_line_style(RGBColor(150, 156, 166))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        for (a, pts) in &curves {
            let colour = arm_colour(fam, a);
            let width = if a.arm.variant == Variant::Transition {
                1
            } else {
                2
            };
            chart
                .draw_series(LineSeries::new(
                    pts.iter().copied(),
                    colour.stroke_width(width),
                ))
                .map_err(|e| err(e.to_string()))?;
        }
    }
    legend(&bottom, &legend_items(fam)).map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// The legend's entries: the best and worst transition, the baselines.
fn legend_items(fam: &FamilyResult) -> Vec<(String, RGBColor)> {
    let mut items = Vec::new();
    let r = fam.ranked();
    if let Some(b) = r.first() {
        items.push((
            format!("best transition ({})", b.arm.label),
            rank_colour(0.0),
        ));
    }
    if r.len() > 1 {
        let w = r.last().expect("two or more");
        items.push((
            format!("worst transition ({})", w.arm.label),
            rank_colour(1.0),
        ));
    }
    items.push(("pure BC".into(), PURE_BC));
    items.push(("pure RL (scratch)".into(), PURE_RL));
    if fam
        .arms
        .iter()
        .any(|a| matches!(a.arm.variant, Variant::PureRlFrom(_)))
    {
        items.push(("pure RL (from a parent)".into(), PURE_RL_PARENT));
    }
    items
}

/// Colour swatches with labels, in rows that wrap at the area's width.
fn legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    items: &[(String, RGBColor)],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let font = ("sans-serif", 13).into_font();
    let width = area.dim_in_pixel().0 as i32;
    let (mut x, mut y) = (20, 8);
    for (label, colour) in items {
        let w = 44 + 7 * label.chars().count() as i32;
        if x + w > width && x > 20 {
            x = 20;
            y += 20;
        }
        area.draw(&Rectangle::new(
            [(x, y + 1), (x + 26, y + 13)],
            colour.filled(),
        ))?;
        area.draw(&Rectangle::new(
            [(x, y + 1), (x + 26, y + 13)],
            BLACK.stroke_width(1),
        ))?;
        area.draw(&Text::new(label.clone(), (x + 32, y), font.clone()))?;
        x += w + 12;
    }
    Ok(())
}

/// The Fig. 3 analogue: transition point against final union score.
pub fn fig3_png(fam: &FamilyResult, path: &Path) -> Result<()> {
    report::register_font();
    let err = |e: String| anyhow!("{}: {e}", path.display());
    let root = BitMapBackend::new(path, (1000, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let (top, bottom) = root.split_vertically(570);
    let points: Vec<(&ArmResult, f64, Stat, f64, f64)> = fam
        .ranked()
        .into_iter()
        .filter_map(|a| {
            let t = a.arm.schedule.transition()? as f64;
            let u = a.union()?;
            Some((a, t.max(1.0), u, u.interval.lo, u.interval.hi))
        })
        .collect();
    let baselines: Vec<(String, f64, RGBColor)> = fam
        .arms
        .iter()
        .filter(|a| a.arm.variant != Variant::Transition)
        .filter_map(|a| {
            let name = match a.arm.variant {
                Variant::PureBc => "pure BC".to_string(),
                Variant::PureRl => "pure RL (scratch)".to_string(),
                Variant::PureRlFrom(p) => format!("pure RL (from p{p})"),
                Variant::Transition => unreachable!("filtered out"),
            };
            a.union().map(|u| (name, u.mean, arm_colour(fam, a)))
        })
        .chain(fam.parents.iter().enumerate().filter_map(|(k, p)| {
            p.union
                .map(|u| (format!("parent p{k}"), u.d_star, PARENT_COLOURS[k % 2]))
        }))
        .collect();
    let (x_lo, x_hi) = points.iter().fold((f64::INFINITY, 1.0f64), |(l, h), p| {
        (l.min(p.1), h.max(p.1))
    });
    let (x_lo, x_hi) = (if x_lo.is_finite() { x_lo / 1.5 } else { 1.0 }, x_hi * 1.5);
    let (y_lo, y_hi) = range_of(
        points
            .iter()
            .flat_map(|p| [p.3, p.4])
            .chain(baselines.iter().map(|b| b.1)),
    );
    let mut chart = ChartBuilder::on(&top)
        .caption(
            format!(
                "{} — transition point vs final union d* (mean over seeds, bars: 95% interval)",
                fam.name
            ),
            ("sans-serif", 16),
        )
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((x_lo..x_hi).log_scale(), y_lo..y_hi)
        .map_err(|e| err(e.to_string()))?;
    chart
        .plotting_area()
        .fill(&PANEL)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("transition point: first iteration with w_i < 0.5 (log)")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("union d* (m): distance fetched with P = ½")
        .light_line_style(PANEL.mix(0.0))
        .bold_line_style(RGBColor(150, 156, 166))
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    // Baselines as dashed lines, named in the legend.
    for (_, y, colour) in &baselines {
        chart
            .draw_series(DashedLineSeries::new(
                [(x_lo, *y), (x_hi, *y)],
                8,
                5,
                colour.stroke_width(2),
            ))
            .map_err(|e| err(e.to_string()))?;
    }
    for (a, x, u, lo, hi) in &points {
        let c = rank_colour(fam.shade(&a.arm.label).unwrap_or(0.5));
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(*x, *lo), (*x, *hi)],
                BLACK.stroke_width(1),
            )))
            .map_err(|e| err(e.to_string()))?;
        chart
            .draw_series([
                Circle::new((*x, u.mean), 7, c.filled()),
                Circle::new((*x, u.mean), 7, BLACK.stroke_width(1)),
            ])
            .map_err(|e| err(e.to_string()))?;
    }
    let mut items: Vec<(String, RGBColor)> = legend_items(fam)
        .into_iter()
        .filter(|(l, _)| l.contains("transition"))
        .collect();
    items.extend(
        baselines
            .iter()
            .map(|(l, y, c)| (format!("{l} (dashed) {y:.3}"), *c)),
    );
    legend(&bottom, &items).map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// The CSV behind Fig. 2: one row per run and iteration.
pub fn fig2_csv(fam: &FamilyResult) -> String {
    let mut out =
        String::from("family,arm,kind,seed_index,iteration,bc_weight,score,bc_loss,reward\n");
    for a in &fam.arms {
        for (k, c) in a.curves.iter().enumerate() {
            for i in 0..c.iteration.len() {
                let _ = writeln!(
                    out,
                    "{},{},{},{k},{},{},{},{},{}",
                    fam.name,
                    a.arm.label,
                    kind_name(a.arm.variant),
                    c.iteration[i],
                    c.bc_weight[i],
                    c.score[i],
                    c.bc_loss[i],
                    c.reward[i]
                );
            }
        }
    }
    out
}

fn kind_name(v: Variant) -> String {
    match v {
        Variant::Transition => "transition".into(),
        Variant::PureBc => "pure_bc".into(),
        Variant::PureRl => "pure_rl".into(),
        Variant::PureRlFrom(p) => format!("pure_rl_from_p{p}"),
    }
}

/// The CSV behind Fig. 3: one row per arm.
pub fn fig3_csv(fam: &FamilyResult) -> String {
    let mut out =
        String::from("family,arm,kind,transition,rank,union_mean,union_sd,seeds,union_lo,union_hi,union_per_seed\n");
    let ranked: Vec<String> = fam.ranked().iter().map(|a| a.arm.label.clone()).collect();
    for a in &fam.arms {
        let u = a.union();
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{}",
            fam.name,
            a.arm.label,
            kind_name(a.arm.variant),
            a.arm
                .schedule
                .transition()
                .map(|t| t.to_string())
                .unwrap_or_default(),
            ranked
                .iter()
                .position(|l| *l == a.arm.label)
                .map(|r| (r + 1).to_string())
                .unwrap_or_default(),
            u.map(|u| format!("{:.3}", u.mean)).unwrap_or_default(),
            u.map(|u| format!("{:.3}", u.sd)).unwrap_or_default(),
            u.map(|u| u.n).unwrap_or(0),
            u.map(|u| format!("{:.3}", u.interval.lo))
                .unwrap_or_default(),
            u.map(|u| format!("{:.3}", u.interval.hi))
                .unwrap_or_default(),
            a.unions
                .iter()
                .map(|x| format!("{:.3}", x.d_star))
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    out
}

/// One row of a family's table.
#[derive(Debug, Clone)]
pub struct TableRow {
    /// Who: `parent p0 (…)`, `best BC→RL (…)`, …
    pub who: String,
    /// Per terrain.
    pub terrains: Vec<Option<Stat>>,
    /// Union.
    pub union: Option<Stat>,
}

/// The table: each parent, the best and median BC→RL child, pure BC and
/// pure RL.
pub fn table(fam: &FamilyResult) -> Vec<TableRow> {
    let mut rows = Vec::new();
    for (k, p) in fam.parents.iter().enumerate() {
        rows.push(TableRow {
            who: format!(
                "parent p{k} ({}{})",
                p.name,
                p.species
                    .as_ref()
                    .map(|s| format!(", {s}"))
                    .unwrap_or_default()
            ),
            terrains: p
                .scores
                .iter()
                .map(|s| s.and_then(|x| Stat::of(&[x])))
                .collect(),
            union: p.union.and_then(|x| Stat::of(&[x])),
        });
    }
    let arm_row = |who: String, a: &ArmResult| TableRow {
        who,
        terrains: (0..fam.terrains.len()).map(|t| a.terrain(t)).collect(),
        union: a.union(),
    };
    let ranked = fam.ranked();
    if let Some(b) = ranked.first() {
        rows.push(arm_row(format!("best BC→RL ({})", b.arm.label), b));
    }
    if !ranked.is_empty() {
        let m = ranked[(ranked.len() - 1) / 2];
        rows.push(arm_row(format!("median BC→RL ({})", m.arm.label), m));
    }
    for a in &fam.arms {
        let who = match a.arm.variant {
            Variant::Transition => continue,
            Variant::PureBc => "pure BC".to_string(),
            Variant::PureRl => "pure RL (scratch)".to_string(),
            Variant::PureRlFrom(p) => format!("pure RL (from p{p})"),
        };
        rows.push(arm_row(who, a));
    }
    rows
}

/// The table as CSV (mean, sd, seeds per column).
pub fn table_csv(fam: &FamilyResult, rows: &[TableRow]) -> String {
    let mut out = String::from("family,who");
    for t in fam
        .terrains
        .iter()
        .chain(std::iter::once(&"union".to_string()))
    {
        let _ = write!(out, ",{t} mean,{t} sd,{t} seeds,{t} lo,{t} hi,{t} censored");
    }
    out.push('\n');
    for r in rows {
        let _ = write!(out, "{},\"{}\"", fam.name, r.who);
        for s in r.terrains.iter().chain(std::iter::once(&r.union)) {
            match s {
                Some(s) => {
                    let _ = write!(
                        out,
                        ",{:.3},{:.3},{},{:.3},{:.3},{}",
                        s.mean,
                        s.sd,
                        s.n,
                        s.interval.lo,
                        s.interval.hi,
                        censored_name(s.interval.censored)
                    );
                }
                None => out.push_str(",,,0,,,"),
            }
        }
        out.push('\n');
    }
    out
}

/// How the table's CSV names a censoring: empty for none.
fn censored_name(c: Censoring) -> &'static str {
    if c == Censoring::None {
        ""
    } else {
        c.name()
    }
}

/// `summary.md`.
pub fn summary(
    cfg: &SweepConfig,
    families: &[FamilyResult],
    snap: &Snapshot,
    report_dir: &Path,
) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Sweep {}\n", cfg.name);
    let runs = cfg.runs();
    let done = families
        .iter()
        .flat_map(|f| f.arms.iter())
        .map(|a| a.scores.len())
        .sum::<usize>();
    let _ = writeln!(
        out,
        "{} of {} children trained ({} arms × {} seed(s) × {} famil{}); every child {} env steps. Scores: d* (m), the treat distance fetched with probability ½, from a ladder of {} rungs up to {} m × {} episodes each per terrain, {}, with 95% intervals; union = mean over the family's terrains (their independent errors in quadrature). A comparison is *shown* only when the intervals separate.{}\n",
        done,
        runs.len(),
        cfg.arms().len(),
        cfg.seeds.len(),
        cfg.families.len(),
        if cfg.families.len() == 1 { "y" } else { "ies" },
        cfg.budget.env_steps,
        cfg.evaluation.rungs,
        cfg.evaluation.max_distance,
        cfg.evaluation.envs_per_rung,
        if cfg.evaluation.stochastic { "sampled actions" } else { "policy mean" },
        if snap.complete { "" } else { " **The sweep is not complete: the figures show the runs done so far.**" }
    );
    for (f, fam) in families.iter().enumerate() {
        let _ = writeln!(out, "## Family {}\n", fam.name);
        let b = cfg.child_budget(fam.terrains.len());
        let parents: Vec<String> = fam
            .parents
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let how = match &cfg.families[f].parents[k].checkpoint {
                    Some(c) => format!("from {}", c.display()),
                    None => "trained by the sweep".into(),
                };
                format!("p{k} = {} ({how})", p.name)
            })
            .collect();
        let _ = writeln!(
            out,
            "Parents: {}. Each child: {} iterations ({} env steps) on {}, each terrain relabelled by the parent whose niche it is.\n",
            parents.join(", "),
            b.iterations,
            b.env_steps.unwrap_or(0),
            fam.terrains.join(" + ")
        );
        let _ = writeln!(
            out,
            "Figures: `fig2_{0}.png` (CSV `fig2_{0}.csv`), `fig3_{0}.png` (CSV `fig3_{0}.csv`); table `table_{0}.csv`.\n",
            fam.name
        );
        let rows = table(fam);
        let _ = write!(out, "| who |");
        for t in &fam.terrains {
            let _ = write!(out, " {t} |");
        }
        let _ = writeln!(out, " union |");
        let _ = writeln!(out, "|---|{}---|", "---|".repeat(fam.terrains.len()));
        for r in &rows {
            let _ = write!(out, "| {} |", r.who);
            for s in r.terrains.iter().chain(std::iter::once(&r.union)) {
                let _ = write!(out, " {} |", Stat::text(*s));
            }
            out.push('\n');
        }
        let _ = writeln!(
            out,
            "\n(d* in m: mean over seeds, ± sample sd where there is more than one seed, [95% interval]; ≥ / ≤: beyond the ladder's last / first rung)\n"
        );
        let _ = writeln!(out, "Claims of the paper, on this sweep:\n");
        for (v, text) in claims(fam, cfg.report.early_transition) {
            let _ = writeln!(out, "- {} — {text}", v.text());
        }
        let ranked = fam.ranked();
        let _ = writeln!(out, "\nTransitions by final union score (best first):\n");
        for (i, a) in ranked.iter().enumerate() {
            let _ = writeln!(
                out,
                "{}. {} (transition at iteration {}): {}",
                i + 1,
                a.arm.label,
                a.arm
                    .schedule
                    .transition()
                    .map(|t| t.to_string())
                    .unwrap_or("—".into()),
                Stat::text(a.union())
            );
        }
        let missing: Vec<String> = fam
            .arms
            .iter()
            .flat_map(|a| a.missing.iter())
            .map(|(n, s)| format!("{n} ({s})"))
            .collect();
        if !missing.is_empty() {
            let _ = writeln!(out, "\nRuns without a result: {}.", missing.join(", "));
        }
        out.push('\n');
    }
    let failed: Vec<String> = snap
        .jobs
        .iter()
        .filter(|j| j.state == JobState::Failed)
        .map(|j| {
            format!(
                "- job {} ({}): {}",
                j.id,
                j.spec.kind(),
                j.failures.last().cloned().unwrap_or_default()
            )
        })
        .collect();
    if !failed.is_empty() {
        let _ = writeln!(out, "## Failed jobs\n\n{}\n", failed.join("\n"));
    }
    let _ = writeln!(out, "## Watch the best species walk\n");
    out.push_str(&report::best_table(snap, report_dir));
    let _ = writeln!(
        out,
        "\nThe pedigree of the sweep's species: `pedigree.svg`, its scores `scores.csv` / `scores.png`, its event log `pedigree.md`."
    );
    out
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
                "claims": claims(fam, cfg.report.early_transition)
                    .iter()
                    .map(|(v, t)| serde_json::json!({"verdict": format!("{v:?}"), "text": t}))
                    .collect::<Vec<_>>(),
            }),
        );
    }
    put("sweep.json", serde_json::to_string_pretty(&by_family)?)?;
    Ok(dir)
}

/// Families and scores made up for the tests of this crate.
#[cfg(test)]
pub(crate) mod fixtures {
    use super::*;
    use pedigree_proto::BlendSchedule;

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

#[cfg(test)]
mod tests {
    use super::fixtures::s;
    use super::*;

    #[test]
    fn table_cells_carry_the_interval_and_the_censoring() {
        let mut top = s(20.0, 0.0);
        top.lo = 18.0;
        top.censored = Censoring::Above;
        assert_eq!(Stat::text(Stat::of(&[top])), "≥ 20.000 [18.00, 20.00]");
        let two = Stat::of(&[s(2.0, 0.5), s(4.0, 0.5)]).unwrap();
        assert_eq!(Stat::text(Some(two)), "3.000 ± 1.414 [2.65, 3.35]");
    }
}
