//! One run scored checkpoint by checkpoint (`pedigree eval
//! --all-checkpoints --plot`): d\* with its 95% interval against the
//! training iteration, a line per terrain (policy mean solid, sampled
//! actions dashed), so a reader sees at a glance whether the last
//! checkpoint sits on a plateau or in a dip.

use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

use pedigree_proto::eval::EvalAlongRun;
use pedigree_proto::ScoreInterval;

/// Line colours, one per terrain (Okabe–Ito, colour-blind safe), reused
/// in turn past the eighth terrain.
const COLOURS: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(240, 228, 66),
    RGBColor(0, 0, 0),
];

/// One drawn line: a terrain's d\* by iteration, of one kind of actions.
#[derive(Debug, Clone, PartialEq)]
pub struct AlongSeries {
    /// `terrain (mean)` or `terrain (sampled)`.
    pub label: String,
    /// Which terrain (index into the reports' terrains): its colour.
    pub terrain: usize,
    /// Sampled actions (drawn dashed) rather than the policy mean.
    pub sampled: bool,
    /// (iteration, d\* with interval), by iteration.
    pub points: Vec<(u64, ScoreInterval)>,
}

/// The lines of `along`: per terrain the headline actions, and sampled
/// actions beside them where they were scored. A terrain is matched by
/// its name, so a report that lacks one leaves a gap, not a shifted line.
pub fn series(along: &EvalAlongRun) -> Vec<AlongSeries> {
    let Some(first) = along.reports.first() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for (t, row) in first.terrains.iter().enumerate() {
        let name = &row.headline.terrain;
        let rows = along.reports.iter().filter_map(|r| {
            r.terrains
                .iter()
                .find(|x| &x.headline.terrain == name)
                .map(|x| (r.iteration, &x.headline))
        });
        let headline: Vec<(u64, ScoreInterval)> = rows.clone().map(|(i, h)| (i, h.score)).collect();
        let sampled: Vec<(u64, ScoreInterval)> = rows
            .filter_map(|(i, h)| h.sampled.map(|s| (i, s)))
            .collect();
        out.push(AlongSeries {
            label: format!("{name} ({})", row.headline.actions),
            terrain: t,
            sampled: row.headline.actions == "sampled",
            points: headline,
        });
        if !sampled.is_empty() {
            out.push(AlongSeries {
                label: format!("{name} (sampled)"),
                terrain: t,
                sampled: true,
                points: sampled,
            });
        }
    }
    out
}

/// Draws `along` into the PNG `path`.
pub fn along_png(along: &EvalAlongRun, path: &Path) -> Result<()> {
    crate::evolution::register_font();
    let err = |e: String| anyhow!("{}: {e}", path.display());
    let lines = series(along);
    let all = || lines.iter().flat_map(|s| s.points.iter());
    let x_lo = all().map(|p| p.0).min().unwrap_or(0) as f64;
    let x_hi = (all().map(|p| p.0).max().unwrap_or(1) as f64).max(x_lo + 1.0);
    let pad = (x_hi - x_lo) * 0.03;
    let y_hi = all().map(|p| p.1.hi).fold(1.0f64, f64::max) * 1.1;
    let root = BitMapBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{} — d* by checkpoint (bars: 95% interval)",
                along.checkpoints.display()
            ),
            ("sans-serif", 15),
        )
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(x_lo - pad..x_hi + pad, 0f64..y_hi)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("iteration")
        .y_desc("d* (m)")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .light_line_style(WHITE)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    for line in &lines {
        let colour = COLOURS[line.terrain % COLOURS.len()];
        let xy: Vec<(f64, f64)> = line
            .points
            .iter()
            .map(|(i, s)| (*i as f64, s.d_star))
            .collect();
        let style = colour.stroke_width(if line.sampled { 1 } else { 2 });
        let series = if line.sampled {
            chart.draw_series(DashedLineSeries::new(xy.iter().copied(), 6, 4, style))
        } else {
            chart.draw_series(LineSeries::new(xy.iter().copied(), style))
        }
        .map_err(|e| err(e.to_string()))?;
        series
            .label(line.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
        if !line.sampled {
            for (i, s) in &line.points {
                let x = *i as f64;
                chart
                    .draw_series([PathElement::new(
                        vec![(x, s.lo), (x, s.hi)],
                        colour.mix(0.5).stroke_width(1),
                    )])
                    .map_err(|e| err(e.to_string()))?;
            }
            chart
                .draw_series(xy.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(|e| err(e.to_string()))?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use pedigree_proto::commands::Protocol;
    use pedigree_proto::eval::{EvalReport, LadderPlan, TerrainReport};
    use pedigree_proto::TerrainEval;

    fn row(terrain: &str, d: f64, sampled: Option<f64>) -> TerrainReport {
        TerrainReport {
            headline: TerrainEval {
                terrain: terrain.into(),
                score: ScoreInterval::exact(d),
                actions: "mean".into(),
                treats_per_episode: 1.0,
                mean_return: None,
                episodes: 8,
                sampled: sampled.map(ScoreInterval::exact),
            },
            ladder_mean: None,
            ladder_sampled: None,
            saturate_mean: None,
            saturate_sampled: None,
        }
    }

    fn report(iteration: u64, terrains: Vec<TerrainReport>) -> EvalReport {
        EvalReport {
            checkpoint: format!("ckpt_{iteration:06}.json").into(),
            iteration,
            protocol: Protocol::Ladder,
            ladder: LadderPlan::default(),
            terrains,
        }
    }

    #[test]
    fn each_terrain_is_a_line_matched_by_name_with_sampled_beside_it() {
        let along = EvalAlongRun {
            checkpoints: "run/checkpoints".into(),
            reports: vec![
                report(
                    10,
                    vec![
                        row("flat:0:0", 2.0, Some(1.5)),
                        row("rough:0.5:0", 1.0, None),
                    ],
                ),
                // The terrains in the other order: still matched by name.
                report(
                    20,
                    vec![
                        row("rough:0.5:0", 3.0, None),
                        row("flat:0:0", 4.0, Some(3.5)),
                    ],
                ),
            ],
        };
        let lines = series(&along);
        let labels: Vec<&str> = lines.iter().map(|l| l.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "flat:0:0 (mean)",
                "flat:0:0 (sampled)",
                "rough:0.5:0 (mean)"
            ]
        );
        let d = |l: &AlongSeries| {
            l.points
                .iter()
                .map(|p| (p.0, p.1.d_star))
                .collect::<Vec<_>>()
        };
        assert_eq!(d(&lines[0]), [(10, 2.0), (20, 4.0)]);
        assert_eq!(d(&lines[1]), [(10, 1.5), (20, 3.5)]);
        assert_eq!(d(&lines[2]), [(10, 1.0), (20, 3.0)]);
        assert!(lines[1].sampled && !lines[0].sampled);
        assert_eq!(lines[2].terrain, 1, "its own colour");
    }

    #[test]
    fn the_plot_is_a_png_even_for_a_single_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("along.png");
        let along = EvalAlongRun {
            checkpoints: "run/checkpoints".into(),
            reports: vec![report(5, vec![row("flat:0:0", 2.0, None)])],
        };
        along_png(&along, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        // No checkpoint at all still draws empty axes rather than failing.
        along_png(
            &EvalAlongRun {
                checkpoints: "none".into(),
                reports: vec![],
            },
            &path,
        )
        .unwrap();
    }
}
