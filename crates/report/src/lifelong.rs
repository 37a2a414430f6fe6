//! Lifelong learning, generation by generation: the best union d\* of each
//! generation (with its interval, and whether it is *shown* above the one
//! before), the best d\* per terrain, ANNECS and the hardest terrain the
//! pool has admitted by then; each child's margin over its better parent
//! on the child's own union; the pedigree coloured by that margin and a
//! plot of the best union by generation. Every species is scored on every
//! active terrain, so generations compare on the same terrains: the union
//! is the mean over the pool's active terrains.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

use pedigree_evo::ids::{SpeciesId, TerrainId};
use pedigree_evo::pool::annecs;
use pedigree_evo::records::{Species, TerrainStatus};
use pedigree_proto::{ScoreInterval, Verdict};
use pedigree_runtime::snapshot::Snapshot;

use crate::evolution as report;

/// One generation of the pedigree.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerationRow {
    /// The generation.
    pub generation: u32,
    /// Its species.
    pub species: Vec<SpeciesId>,
    /// Its best species on the union of the active pool, with the score.
    pub best: Option<(SpeciesId, ScoreInterval)>,
    /// Its best species on each active terrain.
    pub best_per_terrain: Vec<(TerrainId, SpeciesId, ScoreInterval)>,
    /// ANNECS by the end of this generation.
    pub annecs: usize,
    /// The hardest terrain (by difficulty) in the pool by this generation:
    /// a gen-0 terrain or one admitted by the minimal criterion.
    pub hardest: Option<TerrainId>,
    /// Whether its best union is shown above the previous generation's.
    pub beats_previous: Option<Verdict>,
}

/// The rows of [`GenerationRow`], generation 0 first.
pub fn generations(snap: &Snapshot) -> Vec<GenerationRow> {
    let mut by_gen: BTreeMap<u32, Vec<&Species>> = BTreeMap::new();
    for s in &snap.species {
        by_gen.entry(s.generation).or_default().push(s);
    }
    let annecs = annecs(&snap.terrains, snap.max_generation());
    let active: Vec<TerrainId> = snap
        .terrains
        .iter()
        .filter(|t| t.status == TerrainStatus::Active)
        .map(|t| t.id)
        .collect();
    let mut rows: Vec<GenerationRow> = Vec::new();
    for (&g, members) in &by_gen {
        let best = members
            .iter()
            .filter_map(|s| snap.union_interval(s.id).map(|u| (s.id, u)))
            .max_by(|a, b| a.1.d_star.total_cmp(&b.1.d_star));
        let best_per_terrain = active
            .iter()
            .filter_map(|&t| {
                members
                    .iter()
                    .filter_map(|s| snap.scores.get(&(s.id, t)).map(|e| (s.id, e.interval)))
                    .max_by(|a, b| a.1.d_star.total_cmp(&b.1.d_star))
                    .map(|(s, i)| (t, s, i))
            })
            .collect();
        let hardest = snap
            .terrains
            .iter()
            .filter(|t| t.generation <= g && (t.admitted || t.parent.is_none()))
            .filter(|t| matches!(t.status, TerrainStatus::Active | TerrainStatus::Archived))
            .max_by(|a, b| a.genome.difficulty.total_cmp(&b.genome.difficulty))
            .map(|t| t.id);
        let beats_previous = match (rows.last().and_then(|r| r.best), best) {
            (Some((_, prev)), Some((_, now))) => Some(Verdict::above_all(&now, &[prev])),
            _ => None,
        };
        rows.push(GenerationRow {
            generation: g,
            species: members.iter().map(|s| s.id).collect(),
            best,
            best_per_terrain,
            annecs: annecs.iter().find(|(x, _)| *x == g).map_or(0, |(_, n)| *n),
            hardest,
            beats_previous,
        });
    }
    rows
}

/// A child against its better parent, on the child's own union (the
/// terrains it trained on).
#[derive(Debug, Clone, PartialEq)]
pub struct Margin {
    /// The child.
    pub child: SpeciesId,
    /// The parent that scores higher on the child's union.
    pub parent: SpeciesId,
    /// The child's d\* on its union.
    pub child_union: ScoreInterval,
    /// That parent's d\* on the child's union.
    pub parent_union: ScoreInterval,
    /// child − parent, with an interval from both sides' errors in
    /// quadrature (the two are scored by separate episodes).
    pub margin: ScoreInterval,
}

/// The difference `a − b` of two independently measured scores.
pub fn difference(a: &ScoreInterval, b: &ScoreInterval) -> ScoreInterval {
    let d = a.d_star - b.d_star;
    let down = ((a.d_star - a.lo).powi(2) + (b.hi - b.d_star).powi(2)).sqrt();
    let up = ((a.hi - a.d_star).powi(2) + (b.d_star - b.lo).powi(2)).sqrt();
    ScoreInterval {
        d_star: d,
        lo: d - down,
        hi: d + up,
        censored: pedigree_proto::Censoring::None,
    }
}

/// d\* of `species` on `terrains` (mean, errors in quadrature).
fn on(snap: &Snapshot, species: SpeciesId, terrains: &[TerrainId]) -> Option<ScoreInterval> {
    let s: Option<Vec<ScoreInterval>> = terrains
        .iter()
        .map(|t| snap.scores.get(&(species, *t)).map(|e| e.interval))
        .collect();
    ScoreInterval::mean_of(&s?)
}

/// Every child's margin over its better parent; children whose union or
/// parents are not all scored are left out.
pub fn margins(snap: &Snapshot) -> Vec<Margin> {
    let mut out = Vec::new();
    for s in snap.species.iter().filter(|s| s.generation > 0) {
        let Some(child_union) = on(snap, s.id, &s.niche) else {
            continue;
        };
        let best = snap
            .edges
            .iter()
            .filter(|e| e.child == s.id)
            .filter_map(|e| on(snap, e.parent, &s.niche).map(|u| (e.parent, u)))
            .max_by(|a, b| a.1.d_star.total_cmp(&b.1.d_star));
        if let Some((parent, parent_union)) = best {
            out.push(Margin {
                child: s.id,
                parent,
                child_union,
                parent_union,
                margin: difference(&child_union, &parent_union),
            });
        }
    }
    out
}

fn margin_words(m: &ScoreInterval) -> &'static str {
    if m.lo > 0.0 {
        "child shown above"
    } else if m.hi < 0.0 {
        "child shown below"
    } else {
        "not shown"
    }
}

/// The lifelong sections of `summary.md`.
pub fn summary(snap: &Snapshot) -> String {
    let rows = generations(snap);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Every species is scored on every active terrain: the union is the mean d* over the pool's {} active terrains, so generations compare on the same terrains. `generations.png`, `generations.csv`; margins `margins.csv`, the pedigree coloured by margin `pedigree-margin.svg`.\n",
        snap.terrains.iter().filter(|t| t.status == TerrainStatus::Active).count()
    );
    let _ = writeln!(out, "| generation | species | best union d* (m) [95%] | above the generation before | best d* per terrain | ANNECS | hardest terrain in the pool |\n|---|---|---|---|---|---|---|");
    for r in &rows {
        let best = r
            .best
            .map_or("–".to_string(), |(s, u)| format!("s{s}: {u}"));
        let beats = r.beats_previous.map_or("–", |v| v.words());
        let per: Vec<String> = r
            .best_per_terrain
            .iter()
            .map(|(t, s, i)| format!("{} s{s} {:.2}", snap.label(*t), i.d_star))
            .collect();
        let hardest = r.hardest.map_or("–".to_string(), |t| snap.label(t));
        let _ = writeln!(
            out,
            "| {} | {} | {best} | {beats} | {} | {} | {hardest} |",
            r.generation,
            r.species.len(),
            per.join("; "),
            r.annecs
        );
    }
    let shown = rows
        .iter()
        .filter(|r| r.beats_previous == Some(Verdict::Shown))
        .count();
    let compared = rows.iter().filter(|r| r.beats_previous.is_some()).count();
    let _ = writeln!(
        out,
        "\nA generation's best is shown above the one before in {shown} of {compared} steps.\n"
    );
    // Steps too small to separate can still add up over the generations.
    if let (Some(first), Some(last)) = (rows.first(), rows.last()) {
        if let (Some((s0, u0)), Some((sl, ul))) = (first.best, last.best) {
            if last.generation > first.generation {
                let _ = writeln!(
                    out,
                    "Generation {}'s best against generation {}'s: {} (s{sl} {ul} against s{s0} {u0}).\n",
                    last.generation,
                    first.generation,
                    Verdict::above_all(&ul, &[u0]).words()
                );
            }
        }
    }
    let _ = writeln!(out, "Each child against its better parent, on the child's own union (the terrains it trained on); the margin's interval adds both errors in quadrature.\n");
    let _ = writeln!(out, "| child | gen | better parent | child d* | parent d* | margin [95%] | verdict |\n|---|---|---|---|---|---|---|");
    for m in margins(snap) {
        let gen = snap
            .species
            .iter()
            .find(|s| s.id == m.child)
            .map_or(0, |s| s.generation);
        let _ = writeln!(
            out,
            "| s{} | {gen} | s{} | {} | {} | {:+.2} [{:+.2}, {:+.2}] | {} |",
            m.child,
            m.parent,
            m.child_union,
            m.parent_union,
            m.margin.d_star,
            m.margin.lo,
            m.margin.hi,
            margin_words(&m.margin)
        );
    }
    out
}

/// `generations.csv`: one row per generation.
pub fn generations_csv(snap: &Snapshot) -> String {
    let mut out = String::from(
        "generation,species,best,best_union,best_lo,best_hi,beats_previous,annecs,hardest\n",
    );
    for r in generations(snap) {
        let (best, u) = match r.best {
            Some((s, u)) => (format!("s{s}"), Some(u)),
            None => (String::new(), None),
        };
        let f = |x: Option<f64>| x.map_or(String::new(), |x| format!("{x:.3}"));
        let _ = writeln!(
            out,
            "{},{},{best},{},{},{},{},{},\"{}\"",
            r.generation,
            r.species.len(),
            f(u.map(|u| u.d_star)),
            f(u.map(|u| u.lo)),
            f(u.map(|u| u.hi)),
            r.beats_previous.map_or("", |v| v.words()),
            r.annecs,
            r.hardest.map_or(String::new(), |t| snap.label(t))
        );
    }
    out
}

/// `margins.csv`: one row per child.
pub fn margins_csv(snap: &Snapshot) -> String {
    let mut out = String::from(
        "child,parent,child_union,child_lo,child_hi,parent_union,parent_lo,parent_hi,margin,margin_lo,margin_hi\n",
    );
    for m in margins(snap) {
        let _ = writeln!(
            out,
            "s{},s{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}",
            m.child,
            m.parent,
            m.child_union.d_star,
            m.child_union.lo,
            m.child_union.hi,
            m.parent_union.d_star,
            m.parent_union.lo,
            m.parent_union.hi,
            m.margin.d_star,
            m.margin.lo,
            m.margin.hi
        );
    }
    out
}

/// A diverging fill for a margin: red below 0, grey near it, green above,
/// saturating at ±`scale` metres.
pub fn margin_colour(margin: Option<f64>, scale: f64) -> String {
    let Some(m) = margin else {
        return "#dddddd".into();
    };
    let f = (m / scale).clamp(-1.0, 1.0);
    let mix = |a: f64, b: f64, t: f64| (a + (b - a) * t).round() as u8;
    let (r, g, b) = if f >= 0.0 {
        (
            mix(235.0, 40.0, f),
            mix(235.0, 160.0, f),
            mix(235.0, 70.0, f),
        )
    } else {
        (
            mix(235.0, 200.0, -f),
            mix(235.0, 50.0, -f),
            mix(235.0, 40.0, -f),
        )
    };
    format!("#{r:02x}{g:02x}{b:02x}")
}

/// The pedigree with each child coloured by its margin over its better
/// parent (green above, red below; gen-0 specialists grey).
pub fn svg_by_margin(snap: &Snapshot) -> String {
    svg_by_margin_linked(snap, &|_| None)
}

/// [`svg_by_margin`] with nodes linked as [`report::svg_linked`] does.
pub fn svg_by_margin_linked(snap: &Snapshot, href: &dyn Fn(&Species) -> Option<String>) -> String {
    let m = margins(snap);
    let scale = m
        .iter()
        .map(|x| x.margin.d_star.abs())
        .fold(1.0f64, f64::max);
    report::svg_linked(
        snap,
        &format!("coloured by margin over the better parent (±{scale:.1} m at full colour)"),
        &|s: &Species| {
            margin_colour(
                m.iter().find(|x| x.child == s.id).map(|x| x.margin.d_star),
                scale,
            )
        },
        href,
    )
}

/// `generations.png`: the best union d\* of each generation with its
/// interval.
pub fn generations_png(snap: &Snapshot, path: &Path) -> Result<()> {
    report::register_font();
    let err = |e: String| anyhow!("{}: {e}", path.display());
    let rows = generations(snap);
    let points: Vec<(u32, ScoreInterval)> = rows
        .iter()
        .filter_map(|r| r.best.map(|(_, u)| (r.generation, u)))
        .collect();
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let g_max = rows.last().map_or(1, |r| r.generation).max(1) as f64;
    let y_hi = points.iter().map(|p| p.1.hi).fold(1.0f64, f64::max) * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{} — best union d* by generation (bars: 95% interval)",
                snap.name
            ),
            ("sans-serif", 16),
        )
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(-0.5f64..g_max + 0.5, 0f64..y_hi)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("generation")
        .y_desc("best union d* (m)")
        .x_labels(rows.len().max(2))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    chart
        .draw_series(LineSeries::new(
            points.iter().map(|(g, u)| (*g as f64, u.d_star)),
            RGBColor(0, 114, 178).stroke_width(2),
        ))
        .map_err(|e| err(e.to_string()))?;
    for (g, u) in &points {
        let x = *g as f64;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x, u.lo), (x, u.hi)],
                BLACK.stroke_width(2),
            )))
            .map_err(|e| err(e.to_string()))?;
        chart
            .draw_series([
                Circle::new((x, u.d_star), 6, RGBColor(0, 114, 178).filled()),
                Circle::new((x, u.d_star), 6, BLACK.stroke_width(1)),
            ])
            .map_err(|e| err(e.to_string()))?;
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use pedigree_proto::Censoring;

    fn s(d: f64, lo: f64, hi: f64) -> ScoreInterval {
        ScoreInterval {
            d_star: d,
            lo,
            hi,
            censored: Censoring::None,
        }
    }

    #[test]
    fn a_margin_adds_both_errors_in_quadrature_side_by_side() {
        // 6 [5, 8] − 4 [1, 5]: 2, down √(1² + 1²), up √(2² + 3²).
        let m = difference(&s(6.0, 5.0, 8.0), &s(4.0, 1.0, 5.0));
        assert!((m.d_star - 2.0).abs() < 1e-12);
        assert!((m.lo - (2.0 - 2f64.sqrt())).abs() < 1e-12);
        assert!((m.hi - (2.0 + 13f64.sqrt())).abs() < 1e-12);
        assert_eq!(margin_words(&m), "child shown above");
        assert_eq!(
            margin_words(&difference(&s(4.0, 3.0, 5.0), &s(4.5, 4.0, 5.0))),
            "not shown"
        );
        assert_eq!(
            margin_words(&difference(&s(1.0, 0.5, 1.5), &s(6.0, 5.0, 7.0))),
            "child shown below"
        );
    }

    #[test]
    fn margin_colours_run_from_red_through_grey_to_green() {
        assert_eq!(margin_colour(Some(0.0), 5.0), "#ebebeb");
        assert_eq!(margin_colour(Some(5.0), 5.0), "#28a046");
        assert_eq!(margin_colour(Some(-50.0), 5.0), "#c83228");
        assert_eq!(margin_colour(None, 5.0), "#dddddd");
    }
}
