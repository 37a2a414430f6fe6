//! An evolution's `runs/<name>/report/`: the pedigree as DOT and SVG (nodes
//! coloured by generation, labelled with niche and union score), the score
//! matrix as CSV and a PNG heatmap, ANNECS per generation, `summary.md`, and
//! the recorded episode of each terrain's best species. Also the renderings
//! behind `pedigree tree`.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_proto::{ScoreInterval, Verdict};
use plotters::prelude::*;

use pedigree_evo::ids::{SpeciesId, TerrainId};
use pedigree_evo::pool::annecs;
use pedigree_evo::records::{BudgetStop, Job, JobState, Species, TerrainStatus};
use pedigree_proto::commands::{Command as _, RecordArgs};
use pedigree_runtime::snapshot::Snapshot;
use pedigree_runtime::store::Store;

use crate::lifelong;

/// Colours by generation (colour-blind friendly, Okabe–Ito).
const GENERATION_COLOURS: [&str; 8] = [
    "#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00", "#CC79A7", "#999999",
];

pub(crate) fn colour(generation: u32) -> &'static str {
    GENERATION_COLOURS[generation as usize % GENERATION_COLOURS.len()]
}

fn node_label(snap: &Snapshot, s: &Species) -> (String, String, String) {
    let mut niche: Vec<String> = s.niche.iter().map(|t| snap.label(*t)).collect();
    // A node holds about 34 characters a line: long niches show terrain ids
    // (the score matrix names them).
    if niche.join(", ").chars().count() > 34 {
        niche = s.niche.iter().map(|t| format!("t{t}")).collect();
    }
    let union = snap
        .union_score(s.id)
        .map(|u| format!("union {u:.2} m"))
        .unwrap_or_else(|| "union –".into());
    (
        format!("{} (gen {})", s.name, s.generation),
        niche.join(", "),
        union,
    )
}

/// The pedigree in Graphviz DOT.
pub fn dot(snap: &Snapshot) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "digraph pedigree {{");
    let _ = writeln!(out, "  rankdir=TB;");
    let _ = writeln!(
        out,
        "  node [shape=box, style=\"rounded,filled\", fontname=\"DejaVu Sans\"];"
    );
    for s in &snap.species {
        let (a, b, c) = node_label(snap, s);
        let _ = writeln!(
            out,
            "  {} [label=\"{}\\n{}\\n{}\", fillcolor=\"{}\"];",
            s.name,
            esc(&a),
            esc(&b),
            esc(&c),
            colour(s.generation)
        );
    }
    for e in &snap.edges {
        let labels: Vec<String> = e.terrains.iter().map(|t| format!("t{t}")).collect();
        let _ = writeln!(
            out,
            "  s{} -> s{} [label=\"{}\"];",
            e.parent,
            e.child,
            esc(&labels.join(","))
        );
    }
    let _ = writeln!(out, "}}");
    out
}

fn esc(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"")
}

pub(crate) fn xml(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The pedigree as a standalone SVG: one row per generation, edges from
/// parents down to children, nodes coloured by generation.
pub fn svg(snap: &Snapshot) -> String {
    svg_with(snap, "coloured by generation", &|s: &Species| {
        colour(s.generation).to_string()
    })
}

/// [`svg`] with each node filled by `fill`, which `subtitle` explains.
pub fn svg_with(snap: &Snapshot, subtitle: &str, fill: &dyn Fn(&Species) -> String) -> String {
    svg_linked(snap, subtitle, fill, &|_| None)
}

/// [`svg_with`] where a node is a link to `href`'s page for its species,
/// when there is one (the report's index links recorded episodes).
pub fn svg_linked(
    snap: &Snapshot,
    subtitle: &str,
    fill: &dyn Fn(&Species) -> String,
    href: &dyn Fn(&Species) -> Option<String>,
) -> String {
    let (w_node, h_node, gap_x, gap_y, margin) = (230.0, 62.0, 30.0, 70.0, 20.0);
    let mut rows: BTreeMap<u32, Vec<&Species>> = BTreeMap::new();
    for s in &snap.species {
        rows.entry(s.generation).or_default().push(s);
    }
    let widest = rows.values().map(|r| r.len()).max().unwrap_or(1).max(1) as f64;
    let title = format!(
        "pedigree of {}: {} species, {subtitle}",
        snap.name,
        snap.species.len()
    );
    // Wide enough for the title too (16 px bold: ~9.5 px a character).
    let width = (margin * 2.0 + widest * w_node + (widest - 1.0) * gap_x)
        .max(margin * 2.0 + title.chars().count() as f64 * 9.5);
    let height = margin * 2.0 + 30.0 + rows.len().max(1) as f64 * (h_node + gap_y);
    let mut pos: HashMap<SpeciesId, (f64, f64)> = HashMap::new();
    for (row, (_, members)) in rows.iter().enumerate() {
        let n = members.len() as f64;
        let row_w = n * w_node + (n - 1.0) * gap_x;
        let x0 = (width - row_w) / 2.0;
        for (i, s) in members.iter().enumerate() {
            pos.insert(
                s.id,
                (
                    x0 + i as f64 * (w_node + gap_x),
                    margin + 30.0 + row as f64 * (h_node + gap_y),
                ),
            );
        }
    }
    let mut out = String::new();
    let _ = writeln!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0}" height="{height:.0}" viewBox="0 0 {width:.0} {height:.0}" font-family="DejaVu Sans, sans-serif">"#
    );
    let _ = writeln!(out, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        out,
        r#"<text x="{margin}" y="{}" font-size="16" font-weight="bold">{}</text>"#,
        margin + 12.0,
        xml(&title)
    );
    for e in &snap.edges {
        let (Some(&(px, py)), Some(&(cx, cy))) = (pos.get(&e.parent), pos.get(&e.child)) else {
            continue;
        };
        let (x1, y1, x2, y2) = (px + w_node / 2.0, py + h_node, cx + w_node / 2.0, cy);
        let my = (y1 + y2) / 2.0;
        let _ = writeln!(
            out,
            r##"<path d="M{x1:.1},{y1:.1} C{x1:.1},{my:.1} {x2:.1},{my:.1} {x2:.1},{y2:.1}" fill="none" stroke="#555" stroke-width="1.5" marker-end="url(#arrow)"/>"##
        );
    }
    let _ = writeln!(
        out,
        r##"<defs><marker id="arrow" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="7" markerHeight="7" orient="auto"><path d="M0,0 L10,5 L0,10 z" fill="#555"/></marker></defs>"##
    );
    for s in &snap.species {
        let (x, y) = pos[&s.id];
        let (a, b, c) = node_label(snap, s);
        let link = href(s);
        if let Some(h) = &link {
            let _ = writeln!(out, r#"<a href="{}">"#, xml(h));
        }
        let _ = writeln!(
            out,
            r##"<g><title>{}</title><rect x="{x:.1}" y="{y:.1}" width="{w_node}" height="{h_node}" rx="8" fill="{}" stroke="#333"/>"##,
            xml(&format!("{} blob {}", s.name, s.blob)),
            fill(s)
        );
        for (i, (text, size)) in [(a, 13), (b, 11), (c, 11)].iter().enumerate() {
            let _ = writeln!(
                out,
                r#"<text x="{:.1}" y="{:.1}" font-size="{size}" text-anchor="middle">{}</text>"#,
                x + w_node / 2.0,
                y + 18.0 + i as f64 * 17.0,
                xml(text)
            );
        }
        let _ = writeln!(out, "</g>");
        if link.is_some() {
            let _ = writeln!(out, "</a>");
        }
    }
    let _ = writeln!(out, "</svg>");
    out
}

/// The pedigree as JSON (species with parents, scores and provenance).
pub fn json(snap: &Snapshot) -> serde_json::Value {
    let species: Vec<_> = snap
        .species
        .iter()
        .map(|s| {
            let parents: Vec<_> = snap
                .edges
                .iter()
                .filter(|e| e.child == s.id)
                .map(|e| serde_json::json!({"species": e.parent, "terrains": e.terrains}))
                .collect();
            let scores: BTreeMap<String, ScoreInterval> = snap
                .scores
                .values()
                .filter(|e| e.species == s.id)
                .map(|e| (format!("t{}", e.terrain), e.interval))
                .collect();
            serde_json::json!({
                "id": s.id,
                "name": s.name,
                "generation": s.generation,
                "blob": s.blob,
                "niche": s.niche,
                "parents": parents,
                "scores": scores,
                "union_score": snap.union_interval(s.id),
                "provenance": s.provenance,
            })
        })
        .collect();
    let terrains: Vec<_> = snap
        .terrains
        .iter()
        .map(|t| {
            serde_json::json!({
                "id": t.id,
                "genome": t.genome,
                "label": t.genome.to_string(),
                "parent": t.parent,
                "status": t.status,
                "generation": t.generation,
                "admitted": t.admitted,
                "novelty": t.novelty,
            })
        })
        .collect();
    serde_json::json!({"run": snap.name, "complete": snap.complete, "species": species, "terrains": terrains})
}

/// The score matrix as CSV: one row per species; per terrain (active, then
/// archived) and for the union, d\* and its 95% interval's ends, m.
pub fn scores_csv(snap: &Snapshot) -> String {
    let ts = snap.matrix_terrains();
    let mut out = String::from("species,generation");
    for t in &ts {
        let l = snap.label(t.id);
        let _ = write!(out, ",{l},{l} lo,{l} hi");
    }
    out.push_str(",union,union lo,union hi\n");
    let cells = |out: &mut String, i: Option<ScoreInterval>| match i {
        Some(i) => {
            let _ = write!(out, ",{:.4},{:.4},{:.4}", i.d_star, i.lo, i.hi);
        }
        None => out.push_str(",,,"),
    };
    for s in &snap.species {
        let _ = write!(out, "{},{}", s.name, s.generation);
        for t in &ts {
            cells(&mut out, snap.scores.get(&(s.id, t.id)).map(|e| e.interval));
        }
        cells(&mut out, snap.union_interval(s.id));
        out.push('\n');
    }
    out
}

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the embedded DejaVu Sans as plotters' `sans-serif`, once.
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// The score matrix as a PNG heatmap (viridis-like ramp, values printed).
pub fn heatmap_png(snap: &Snapshot, path: &Path) -> Result<()> {
    register_font();
    let ts = snap.matrix_terrains();
    let (cell_w, cell_h, left, top) = (120u32, 34u32, 150u32, 70u32);
    let w = left + cell_w * ts.len().max(1) as u32 + 20;
    let h = top + cell_h * snap.species.len().max(1) as u32 + 50;
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    let err = |e: String| anyhow!("{}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let (lo, hi, span) = score_span(snap);
    let title = ("sans-serif", 18).into_font();
    root.draw(&Text::new(
        format!("score matrix of {} (d*, m: fetched with P = ½)", snap.name),
        (10, 10),
        title,
    ))
    .map_err(|e| err(e.to_string()))?;
    let small = ("sans-serif", 12).into_font();
    for (j, t) in ts.iter().enumerate() {
        let x = (left + j as u32 * cell_w) as i32;
        let label = snap.label(t.id)
            + if t.status == TerrainStatus::Archived {
                " (arch.)"
            } else {
                ""
            };
        root.draw(&Text::new(label, (x + 4, top as i32 - 22), small.clone()))
            .map_err(|e| err(e.to_string()))?;
    }
    for (i, s) in snap.species.iter().enumerate() {
        let y = (top + i as u32 * cell_h) as i32;
        root.draw(&Text::new(
            format!("{} (gen {})", s.name, s.generation),
            (10, y + 10),
            small.clone(),
        ))
        .map_err(|e| err(e.to_string()))?;
        for (j, t) in ts.iter().enumerate() {
            let x = (left + j as u32 * cell_w) as i32;
            let cell = [(x, y), (x + cell_w as i32 - 2, y + cell_h as i32 - 2)];
            match snap.scores.get(&(s.id, t.id)) {
                Some(e) => {
                    let f = ((e.score - lo) / span).clamp(0.0, 1.0);
                    let c = ramp(f);
                    root.draw(&Rectangle::new(cell, c.filled()))
                        .map_err(|e| err(e.to_string()))?;
                    let ink = if f > 0.6 { BLACK } else { WHITE };
                    root.draw(&Text::new(
                        format!("{:.2}", e.score),
                        (x + 40, y + 10),
                        small.clone().color(&ink),
                    ))
                    .map_err(|e| err(e.to_string()))?;
                }
                None => {
                    root.draw(&Rectangle::new(cell, RGBColor(230, 230, 230).filled()))
                        .map_err(|e| err(e.to_string()))?;
                }
            }
        }
    }
    root.draw(&Text::new(
        format!("colour: {lo:.2} m (dark) to {hi:.2} m (light); grey = not scored"),
        (10, h as i32 - 30),
        small,
    ))
    .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// The lowest and highest score of the matrix and the span between them
/// (1 when they are equal): what the heatmaps' colour ramp runs over.
pub(crate) fn score_span(snap: &Snapshot) -> (f64, f64, f64) {
    let (lo, hi) = snap
        .scores
        .values()
        .map(|e| e.score)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    (lo, hi, if hi > lo { hi - lo } else { 1.0 })
}

/// A dark-purple → teal → yellow ramp (viridis' endpoints).
pub(crate) fn ramp(f: f64) -> RGBColor {
    let stops = [
        (68.0, 1.0, 84.0),
        (33.0, 145.0, 140.0),
        (253.0, 231.0, 37.0),
    ];
    let (a, b, t) = if f < 0.5 {
        (stops[0], stops[1], f * 2.0)
    } else {
        (stops[1], stops[2], (f - 0.5) * 2.0)
    };
    let mix = |x: f64, y: f64| (x + (y - x) * t).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// The best species of each active terrain, with a link to its recorded
/// episode where `report` holds one.
pub fn best_table(snap: &Snapshot, report: &Path) -> String {
    let mut out = String::from("| terrain | best | d* (m) [95%] | watch it |\n|---|---|---|---|\n");
    for (t, best) in snap.best_per_terrain() {
        match best {
            Some((s, sc)) => {
                let page = episode_dir(report, t.id, s).join("index.html");
                let watch = if page.exists() {
                    format!("[episode](episodes/t{}-s{s}/index.html)", t.id)
                } else {
                    "–".into()
                };
                let _ = writeln!(out, "| {} | s{s} | {sc} | {watch} |", snap.label(t.id));
            }
            None => {
                let _ = writeln!(out, "| {} | – | – | – |", snap.label(t.id));
            }
        }
    }
    out
}

/// `summary.md`; `report` is the folder it goes in (for episode links).
pub fn summary(snap: &Snapshot, report: &Path) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Evolution run `{}`\n", snap.name);
    let done = snap
        .jobs
        .iter()
        .filter(|j| j.state == JobState::Done)
        .count();
    let failed: Vec<&Job> = snap
        .jobs
        .iter()
        .filter(|j| j.state == JobState::Failed)
        .collect();
    let _ = writeln!(
        out,
        "{} — {} species over {} generation(s), {} terrains in the pool ({} active), {done} jobs done, {} failed.\n",
        if snap.complete { "Complete" } else { "In progress" },
        snap.species.len(),
        snap.max_generation() + 1,
        snap.terrains
            .iter()
            .filter(|t| matches!(t.status, TerrainStatus::Active | TerrainStatus::Archived))
            .count(),
        snap.terrains.iter().filter(|t| t.status == TerrainStatus::Active).count(),
        failed.len()
    );
    let _ = writeln!(
        out,
        "Files: `pedigree.svg`, `pedigree-margin.svg`, `pedigree.dot`, `scores.csv`, `scores.png`, `annecs.csv`, `generations.csv`, `generations.png`, `margins.csv`.\n"
    );
    let _ = writeln!(out, "## Species\n");
    out.push_str(&species_table(snap, None));
    let _ = writeln!(out, "\n## Best species per terrain\n");
    out.push_str(&best_table(snap, report));
    let _ = writeln!(
        out,
        "\n## Children against their parents (union of the pool)\n"
    );
    let _ = writeln!(
        out,
        "d* in m with its 95% interval; a child is *shown* to beat its parents only when its interval lies above both of theirs, and the win is PG-1's effect only when both parents mastered their own terrains (otherwise: *parents unfinished*).\n"
    );
    let _ = writeln!(out, "| child | parents | child union d* | parents' union d* | beats both |\n|---|---|---|---|---|");
    for s in snap.species.iter().filter(|s| s.generation > 0) {
        let parents: Vec<SpeciesId> = snap
            .edges
            .iter()
            .filter(|e| e.child == s.id)
            .map(|e| e.parent)
            .collect();
        let child = snap.union_interval(s.id);
        let of_parents: Option<Vec<ScoreInterval>> =
            parents.iter().map(|p| snap.union_interval(*p)).collect();
        let unfinished: Vec<String> = parents
            .iter()
            .filter_map(|p| snap.species.iter().find(|x| x.id == *p))
            .filter(|p| snap.mastered_own(p, None) != Some(true))
            .map(|p| p.name.clone())
            .collect();
        let beats = match (&child, &of_parents) {
            (Some(c), Some(p)) => parents_verdict(Verdict::above_all(c, p), &unfinished),
            _ => "–".into(),
        };
        let names: Vec<String> = parents.iter().map(|p| format!("s{p}")).collect();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {beats} |",
            s.name,
            names.join(" × "),
            child.map_or_else(|| "–".to_string(), |c| c.to_string()),
            of_parents.map_or_else(
                || "–".to_string(),
                |p| p
                    .iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
        );
    }
    let _ = writeln!(out, "\n## Generations\n");
    out.push_str(&lifelong::summary(snap));
    let _ = writeln!(out, "\n## Policy mean against sampled actions\n");
    out.push_str(&mean_vs_sampled(snap));
    let _ = writeln!(
        out,
        "\n## ANNECS (admitted terrains passing the minimal criterion, cumulative)\n"
    );
    let _ = writeln!(out, "| generation | ANNECS |\n|---|---|");
    for (g, n) in annecs(&snap.terrains, snap.max_generation()) {
        let _ = writeln!(out, "| {g} | {n} |");
    }
    if !failed.is_empty() {
        let _ = writeln!(out, "\n## Failed jobs\n");
        for j in failed {
            let _ = writeln!(
                out,
                "- job {} ({}): {}",
                j.id,
                j.spec.kind(),
                j.failures.join("; ")
            );
        }
    }
    let _ = writeln!(out, "\n## Event log\n");
    for (_, e) in &snap.events {
        let _ = writeln!(out, "- {e}");
    }
    out
}

/// A child's verdict against its parents, saying when a parent had not
/// mastered its own terrains (then a win is not PG-1's effect).
pub fn parents_verdict(v: Verdict, unfinished: &[String]) -> String {
    match (v, unfinished.is_empty()) {
        (_, true) => v.words().to_string(),
        (Verdict::Shown, false) => format!(
            "{}, but parents unfinished ({} did not master its own terrain)",
            v.words(),
            unfinished.join(", ")
        ),
        (Verdict::NotShown, false) => {
            format!(
                "{} (parents unfinished: {})",
                v.words(),
                unfinished.join(", ")
            )
        }
    }
}

/// Every species: what it trained on, how long (iterations and env steps,
/// and what stopped it: a minutes cap that binds makes its science depend
/// on the machine), and whether it mastered its own terrains (d\* ≥
/// `threshold`, or the run's `pool.master_threshold`).
pub fn species_table(snap: &Snapshot, threshold: Option<f64>) -> String {
    let threshold = threshold.or(snap.master_threshold);
    let mut out = format!(
        "| species | gen | trained on | iterations (budget) | env steps | minutes | stopped by | own d* (m) [95%] | mastered own (d* ≥ {}) |\n|---|---|---|---|---|---|---|---|---|\n",
        threshold.map_or("?".to_string(), |t| format!("{t} m"))
    );
    for s in &snap.species {
        let p = &s.provenance;
        let niche: Vec<String> = s.niche.iter().map(|t| snap.label(*t)).collect();
        let own = snap
            .own_interval(s)
            .map_or_else(|| "–".to_string(), |o| o.to_string());
        let mastered = match snap.mastered_own(s, threshold) {
            Some(true) => "yes",
            Some(false) => "**no**",
            None => "–",
        };
        let stop = p.stopped_by();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} ({}) | {} | {:.1} | {} | {own} | {mastered} |",
            s.name,
            s.generation,
            niche.join(" + "),
            p.iterations,
            if stop == BudgetStop::Imported {
                "–".to_string()
            } else {
                p.budget.iterations.to_string()
            },
            p.env_steps,
            p.train_s / 60.0,
            stop.words(),
        );
    }
    let capped: Vec<&str> = snap
        .species
        .iter()
        .filter(|s| s.provenance.stopped_by() == BudgetStop::Minutes)
        .map(|s| s.name.as_str())
        .collect();
    if !capped.is_empty() {
        let _ = writeln!(
            out,
            "\nThe minutes cap bound for {}: they trained less than their budget, so this run's results depend on the machine's speed.",
            capped.join(", ")
        );
    }
    out
}

/// d\* of the policy mean against sampled actions on the same ladder, for
/// every (species, terrain) scored both ways: which one is *shown* higher.
pub fn mean_vs_sampled(snap: &Snapshot) -> String {
    let mut rows: Vec<(&Species, TerrainId, ScoreInterval, ScoreInterval)> = Vec::new();
    for s in &snap.species {
        for t in snap.matrix_terrains() {
            if let Some(e) = snap.scores.get(&(s.id, t.id)) {
                if let Some(sampled) = e.sampled {
                    rows.push((s, t.id, e.interval, sampled));
                }
            }
        }
    }
    if rows.is_empty() {
        return "No species was scored with sampled actions too.\n".into();
    }
    let (mut mean_up, mut sampled_up) = (0, 0);
    let mut out = String::from(
        "| species | terrain | own | mean d* (m) [95%] | sampled d* (m) [95%] | shown higher |\n|---|---|---|---|---|---|\n",
    );
    for (s, t, mean, sampled) in &rows {
        let higher = if Verdict::above_all(mean, &[*sampled]) == Verdict::Shown {
            mean_up += 1;
            "mean"
        } else if Verdict::above_all(sampled, &[*mean]) == Verdict::Shown {
            sampled_up += 1;
            "**sampled**"
        } else {
            "neither"
        };
        let _ = writeln!(
            out,
            "| {} | {} | {} | {mean} | {sampled} | {higher} |",
            s.name,
            snap.label(*t),
            if s.niche.contains(t) { "yes" } else { "" },
        );
    }
    let _ = writeln!(
        out,
        "\nOf {} scores, the mean is shown higher in {mean_up}, sampled actions in {sampled_up}, neither in {}.",
        rows.len(),
        rows.len() - mean_up - sampled_up
    );
    out
}

/// The folder of the recorded episode of `species` on `terrain`.
pub fn episode_dir(report: &Path, terrain: TerrainId, species: SpeciesId) -> PathBuf {
    report
        .join("episodes")
        .join(format!("t{terrain}-s{species}"))
}

/// Records an episode (`seconds` long, policy mean, env seed 0) of the best
/// species on each active terrain with `pedigree record`, into
/// `report/episodes/t<terrain>-s<species>/`; episodes already there are
/// kept. `env` is the job template's env config. Returns one line per
/// episode that could not be recorded: a missing recording never stops a
/// report.
pub fn record_best(
    run_dir: &Path,
    store: &Store,
    env: &pedigree_proto::EnvConfig,
    binary: &Path,
    seconds: f32,
) -> Result<Vec<String>> {
    let snap = Snapshot::read(store)?;
    let blobs = pedigree_runtime::blob::BlobStore::open(run_dir.join("blobs"))?;
    let report = run_dir.join("report");
    let mut problems = Vec::new();
    for (t, best) in snap.best_per_terrain() {
        let Some((s, _)) = best else { continue };
        let out = episode_dir(&report, t.id, s);
        if out.join("index.html").exists() {
            continue;
        }
        let what = format!("episode of s{s} on {}", snap.label(t.id));
        let attempt = || -> Result<()> {
            let species = snap
                .species
                .iter()
                .find(|x| x.id == s)
                .ok_or_else(|| anyhow!("no species s{s}"))?;
            let tmp = tempfile::tempdir()?;
            let manifest =
                pedigree_runtime::blob::unpack_checkpoint(&blobs.get(&species.blob)?, tmp.path())?;
            let mut cfg = env.clone();
            cfg.terrains = vec![t.genome];
            let env_file = tmp.path().join("env.toml");
            std::fs::write(&env_file, toml::to_string(&cfg)?)?;
            let args = RecordArgs {
                env: Some(env_file),
                seconds,
                out: out.clone(),
                ..RecordArgs::new(manifest)
            };
            let done = std::process::Command::new(binary)
                .args(args.argv())
                .output()
                .with_context(|| format!("starting {}", binary.display()))?;
            if !done.status.success() {
                bail!(
                    "pedigree record exited with {}: {}",
                    done.status,
                    String::from_utf8_lossy(&done.stderr).trim()
                );
            }
            Ok(())
        };
        if let Err(e) = attempt() {
            problems.push(format!("{what}: {e:#}"));
        }
    }
    Ok(problems)
}

/// Writes `<run>/report/` and returns its path.
pub fn write(run_dir: &Path, store: &Store) -> Result<PathBuf> {
    write_files(run_dir, store, "summary.md")
}

/// Writes the pedigree's report files, its summary under `summary_name`.
pub fn write_files(run_dir: &Path, store: &Store, summary_name: &str) -> Result<PathBuf> {
    let snap = Snapshot::read(store)?;
    let dir = run_dir.join("report");
    std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
    let put = |name: &str, text: String| -> Result<()> {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| p.display().to_string())
    };
    put("pedigree.dot", dot(&snap))?;
    put("pedigree.svg", svg(&snap))?;
    put("pedigree.json", serde_json::to_string_pretty(&json(&snap))?)?;
    put("scores.csv", scores_csv(&snap))?;
    let mut a = String::from("generation,annecs\n");
    for (g, n) in annecs(&snap.terrains, snap.max_generation()) {
        let _ = writeln!(a, "{g},{n}");
    }
    put("annecs.csv", a)?;
    put("generations.csv", lifelong::generations_csv(&snap))?;
    put("margins.csv", lifelong::margins_csv(&snap))?;
    put("pedigree-margin.svg", lifelong::svg_by_margin(&snap))?;
    put(summary_name, summary(&snap, &dir))?;
    heatmap_png(&snap, &dir.join("scores.png"))?;
    lifelong::generations_png(&snap, &dir.join("generations.png"))?;
    crate::page::write(
        &dir,
        &snap,
        &crate::page::Index {
            title: format!("Evolution run {}", snap.name),
            summaries: vec![summary_name.to_string()],
            figures: vec![(
                "generations.png".into(),
                "The best union d* of each generation, with its 95% interval".into(),
            )],
        },
    )?;
    Ok(dir)
}
