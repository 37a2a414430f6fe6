//! The Fig. 2 analogue (terrain score, BC loss and reward against
//! iteration, transitions shaded black = best to white = worst, pure BC
//! purple, pure RL blue) and the Fig. 3 analogue (transition point against
//! final union score), each as a PNG and as the CSV behind it.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

use pedigree_evo::sweep::Variant;

use super::{ArmResult, FamilyResult, Metric, Stat};
use crate::evolution as report;

/// A curve's band over the seeds: (iteration, lowest, highest).
type Band = Vec<(f64, f64, f64)>;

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
        // Seed bands (lowest to highest seed) for the best transition and
        // the baselines: shading every arm's would hide the curves.
        let bands: Vec<(&ArmResult, Band)> = curves
            .iter()
            .filter(|(a, _)| {
                a.arm.variant != Variant::Transition || fam.shade(&a.arm.label) == Some(0.0)
            })
            .map(|(a, _)| {
                let band = a.seed_band(m);
                let w = (band.len() / 60).max(1);
                let lo = smooth(&band.iter().map(|b| (b.0, b.1)).collect::<Vec<_>>(), w);
                let hi = smooth(&band.iter().map(|b| (b.0, b.2)).collect::<Vec<_>>(), w);
                (
                    *a,
                    lo.iter().zip(&hi).map(|(l, h)| (l.0, l.1, h.1)).collect(),
                )
            })
            .filter(|(_, b): &(&ArmResult, Vec<(f64, f64, f64)>)| !b.is_empty())
            .collect();
        let (lo, hi) = range_of(
            curves
                .iter()
                .flat_map(|(_, c)| c.iter().map(|p| p.1))
                .chain(
                    bands
                        .iter()
                        .flat_map(|(_, b)| b.iter().flat_map(|p| [p.1, p.2])),
                ),
        );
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
        for (a, band) in &bands {
            let mut outline: Vec<(f64, f64)> = band.iter().map(|p| (p.0, p.2)).collect();
            outline.extend(band.iter().rev().map(|p| (p.0, p.1)));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    arm_colour(fam, a).mix(0.22).filled(),
                )))
                .map_err(|e| err(e.to_string()))?;
        }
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
            .chain(
                points
                    .iter()
                    .flat_map(|p| p.0.unions.iter().map(|u| u.d_star)),
            )
            .chain(baselines.iter().map(|b| b.1)),
    );
    let mut chart = ChartBuilder::on(&top)
        .caption(
            format!(
                "{} — transition point vs final union d* (mean over seeds, bars: 95% interval over seeds; small rings: each seed)",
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
        // Each seed, small and hollow, beside the mean.
        chart
            .draw_series(
                a.unions
                    .iter()
                    .map(|s| Circle::new((*x * 1.06, s.d_star), 3, BLACK.stroke_width(1))),
            )
            .map_err(|e| err(e.to_string()))?;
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

/// The CSV behind the efficiency claim: each run's union d\* at each
/// checkpoint scored along the way and at its end.
pub fn along_csv(fam: &FamilyResult) -> String {
    let mut out =
        String::from("family,arm,kind,seed_index,env_steps,union_d_star,union_lo,union_hi\n");
    for a in &fam.arms {
        for (k, points) in a.along.iter().enumerate() {
            for (steps, u) in points {
                let _ = writeln!(
                    out,
                    "{},{},{},{k},{steps},{:.3},{:.3},{:.3}",
                    fam.name,
                    a.arm.label,
                    kind_name(a.arm.variant),
                    u.d_star,
                    u.lo,
                    u.hi
                );
            }
        }
    }
    out
}
