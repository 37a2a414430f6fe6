//! `report/index.html`: one page that ties a run's report folder together,
//! opened from the folder in any browser (no server, no script, nothing
//! fetched): the pedigree drawn by generation and by each child's margin
//! over its better parent (a node links to the species' recorded episode),
//! the score matrix as a heatmap with every interval on hover, the figures
//! embedded, the summaries rendered from their Markdown, and a link to
//! every file of the report.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use base64::Engine as _;
use pedigree_evo::records::{Evaluation, JobState, Species, TerrainStatus};
use pedigree_runtime::snapshot::Snapshot;

use crate::evolution::{colour, episode_dir, ramp, score_span, xml};
use crate::{evolution, lifelong};

/// What a page holds beside the pedigree and the score matrix.
pub struct Index {
    /// The page's title (`Evolution run quickstart`).
    pub title: String,
    /// Markdown files of the report folder, rendered in this order (a
    /// missing one is left out).
    pub summaries: Vec<String>,
    /// PNG figures of the report folder with their captions, embedded (a
    /// missing one is left out).
    pub figures: Vec<(String, String)>,
}

/// Writes `dir/index.html` and returns its path.
pub fn write(dir: &Path, snap: &Snapshot, index: &Index) -> Result<PathBuf> {
    let html = render(dir, snap, index)?;
    let path = dir.join("index.html");
    std::fs::write(&path, html).with_context(|| path.display().to_string())?;
    Ok(path)
}

const STYLE: &str = "
body { font-family: 'DejaVu Sans', system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px; padding: 0 1em; color: #222; }
nav a { margin-right: 1em; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 1.6em; }
svg, img { max-width: 100%; height: auto; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: left; }
table.matrix td.score { text-align: right; min-width: 4.5em; cursor: default; }
table.matrix td.score:hover { outline: 2px solid #000; }
table.matrix td.own { font-weight: bold; text-decoration: underline; }
table.matrix td.none { background: #e6e6e6; color: #777; text-align: center; }
figure { margin: 1em 0; }
figcaption { font-size: 0.9em; color: #555; }
.status, .note, .source { color: #555; }
code { background: #f3f3f3; padding: 0 0.2em; }
";

/// The page's HTML; the figures and summaries are read from `dir`.
pub fn render(dir: &Path, snap: &Snapshot, index: &Index) -> Result<String> {
    let mut out = String::new();
    let title = xml(&index.title);
    let _ = writeln!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{title}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{title}</h1>"
    );
    let _ = writeln!(out, "<p class=\"status\">{}</p>", xml(&status_line(snap)));
    out.push_str(
        "<nav><a href=\"#pedigree\">Pedigree</a><a href=\"#scores\">Scores</a><a href=\"#figures\">Figures</a><a href=\"#summaries\">Summaries</a><a href=\"#files\">Files</a></nav>\n",
    );

    out.push_str("<section id=\"pedigree\">\n<h2>Pedigree</h2>\n");
    out.push_str(
        "<p class=\"note\">A node links to the species' recorded episode where the report holds one (the best species of each active terrain); hover a node for its blob.</p>\n",
    );
    let href = |s: &Species| episode_of(dir, snap, s);
    out += &evolution::svg_linked(
        snap,
        "coloured by generation",
        &|s: &Species| colour(s.generation).to_string(),
        &href,
    );
    // Both drawings use a marker `arrow`; ids are unique in a document.
    out += &lifelong::svg_by_margin_linked(snap, &href)
        .replace("id=\"arrow\"", "id=\"arrow-margin\"")
        .replace("url(#arrow)", "url(#arrow-margin)");
    out.push_str("</section>\n");

    out.push_str("<section id=\"scores\">\n<h2>Scores</h2>\n");
    out.push_str(
        "<p class=\"note\">d* (m): the treat distance fetched with probability ½, policy mean. Hover a cell for its 95% interval, the sampled-action score and the episodes behind it; a species' own terrains are underlined; the union is the mean over the active terrains.</p>\n",
    );
    out += &matrix(snap);
    out.push_str("</section>\n");

    out.push_str("<section id=\"figures\">\n<h2>Figures</h2>\n");
    for (file, caption) in &index.figures {
        let path = dir.join(file);
        let Ok(bytes) = std::fs::read(&path) else {
            continue;
        };
        let _ = writeln!(
            out,
            "<figure><img src=\"data:image/png;base64,{}\" alt=\"{}\"><figcaption>{} (<a href=\"{}\">{}</a>)</figcaption></figure>",
            base64::engine::general_purpose::STANDARD.encode(bytes),
            xml(caption),
            xml(caption),
            xml(file),
            xml(file)
        );
    }
    out.push_str("</section>\n");

    out.push_str("<section id=\"summaries\">\n<h2>Summaries</h2>\n");
    for name in &index.summaries {
        let path = dir.join(name);
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let _ = writeln!(
            out,
            "<article><p class=\"source\">Rendered from <a href=\"{}\">{}</a>.</p>\n{}</article>",
            xml(name),
            xml(name),
            markdown(&text)
        );
    }
    out.push_str("</section>\n");

    out.push_str("<section id=\"files\">\n<h2>Files</h2>\n");
    out += &files(dir)?;
    out.push_str("</section>\n</body>\n</html>\n");
    Ok(out)
}

/// `complete · 8 species · 5 active terrains · 13 jobs done, 0 failed`.
fn status_line(snap: &Snapshot) -> String {
    let active = snap
        .terrains
        .iter()
        .filter(|t| t.status == TerrainStatus::Active)
        .count();
    let count = |state: JobState| snap.jobs.iter().filter(|j| j.state == state).count();
    format!(
        "{} · {} species in {} generation(s) · {active} active terrain(s) · {} job(s) done, {} failed",
        if snap.complete { "complete" } else { "not complete" },
        snap.species.len(),
        snap.max_generation() + 1,
        count(JobState::Done),
        count(JobState::Failed)
    )
}

/// The link to a species' recorded episode, when the report holds one.
fn episode_of(dir: &Path, snap: &Snapshot, s: &Species) -> Option<String> {
    snap.best_per_terrain()
        .into_iter()
        .filter(|(_, best)| matches!(best, Some((b, _)) if *b == s.id))
        .map(|(t, _)| t.id)
        .find(|&t| episode_dir(dir, t, s.id).join("index.html").exists())
        .map(|t| format!("episodes/t{t}-s{}/index.html", s.id))
}

/// The score matrix as a table coloured like `scores.png`.
fn matrix(snap: &Snapshot) -> String {
    let terrains = snap.matrix_terrains();
    let (lo, _, span) = score_span(snap);
    let fill = |d: f64| {
        let f = ((d - lo) / span).clamp(0.0, 1.0);
        let c = ramp(f);
        let ink = if f > 0.6 { "#000" } else { "#fff" };
        format!("background: rgb({}, {}, {}); color: {ink}", c.0, c.1, c.2)
    };
    let mut out = String::from("<table class=\"matrix\">\n<thead><tr><th>species</th><th>gen</th>");
    for t in &terrains {
        let archived = if t.status == TerrainStatus::Archived {
            " (archived)"
        } else {
            ""
        };
        let _ = write!(
            out,
            "<th title=\"{}\">{}{archived}</th>",
            xml(&t.genome.to_string()),
            xml(&snap.label(t.id))
        );
    }
    out.push_str("<th>union</th></tr></thead>\n<tbody>\n");
    for s in &snap.species {
        let _ = write!(
            out,
            "<tr><th>{}</th><td>{}</td>",
            xml(&s.name),
            s.generation
        );
        for t in &terrains {
            let own = if s.niche.contains(&t.id) { " own" } else { "" };
            match snap.scores.get(&(s.id, t.id)) {
                Some(e) => {
                    let _ = write!(
                        out,
                        "<td class=\"score{own}\" style=\"{}\" title=\"{}\">{:.2}</td>",
                        fill(e.score),
                        xml(&hover(s, &snap.label(t.id), e)),
                        e.score
                    );
                }
                None => out.push_str("<td class=\"none\" title=\"not scored\">–</td>"),
            }
        }
        match snap.union_interval(s.id) {
            Some(u) => {
                let _ = write!(
                    out,
                    "<td class=\"score\" style=\"{}\" title=\"{}\">{:.2}</td>",
                    fill(u.d_star),
                    xml(&format!(
                        "{}, union of the active terrains: d* {u} m",
                        s.name
                    )),
                    u.d_star
                );
            }
            None => out
                .push_str("<td class=\"none\" title=\"not every active terrain is scored\">–</td>"),
        }
        out.push_str("</tr>\n");
    }
    out.push_str("</tbody>\n</table>\n");
    out
}

/// A cell's hover text: the interval, the sampled score, the episodes.
fn hover(s: &Species, terrain: &str, e: &Evaluation) -> String {
    let mut text = format!("{} on {terrain}: d* {} m (policy mean)", s.name, e.interval);
    if let Some(sampled) = &e.sampled {
        let _ = write!(text, "; sampled actions {sampled} m");
    }
    let _ = write!(
        text,
        "; {} episodes, {:.2} treats an episode",
        e.episodes, e.treats_per_episode
    );
    text
}

/// Markdown (with tables) as HTML.
fn markdown(text: &str) -> String {
    let options =
        pulldown_cmark::Options::ENABLE_TABLES | pulldown_cmark::Options::ENABLE_STRIKETHROUGH;
    let mut html = String::new();
    pulldown_cmark::html::push_html(&mut html, pulldown_cmark::Parser::new_ext(text, options));
    html
}

/// Every file of the report folder (and each recorded episode's page),
/// linked, with its size.
fn files(dir: &Path) -> Result<String> {
    let mut names: Vec<(String, u64)> = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| dir.display().to_string())? {
        let entry = entry?;
        let meta = entry.metadata()?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if meta.is_file() && name != "index.html" {
            names.push((name, meta.len()));
        }
    }
    if let Ok(episodes) = std::fs::read_dir(dir.join("episodes")) {
        for entry in episodes.flatten() {
            let page = entry.path().join("index.html");
            if let Ok(meta) = page.metadata() {
                let name = format!(
                    "episodes/{}/index.html",
                    entry.file_name().to_string_lossy()
                );
                names.push((name, meta.len()));
            }
        }
    }
    names.sort();
    let mut out = String::from("<ul class=\"files\">\n");
    for (name, bytes) in &names {
        let _ = writeln!(
            out,
            "<li><a href=\"{}\">{}</a> ({})</li>",
            xml(name),
            xml(name),
            size(*bytes)
        );
    }
    out.push_str("</ul>\n");
    Ok(out)
}

fn size(bytes: u64) -> String {
    match bytes {
        b if b >= 1 << 20 => format!("{:.1} MB", b as f64 / (1u64 << 20) as f64),
        b if b >= 1 << 10 => format!("{:.1} kB", b as f64 / 1024.0),
        b => format!("{b} B"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_tables_and_sizes_render() {
        let html = markdown("# t\n\n| a | b |\n|---|---|\n| 1 | **2** |\n");
        assert!(
            html.contains("<table>") && html.contains("<strong>2</strong>"),
            "{html}"
        );
        assert_eq!(size(512), "512 B");
        assert_eq!(size(2048), "2.0 kB");
        assert_eq!(size(3 << 20), "3.0 MB");
    }

    #[test]
    fn the_files_list_links_every_file_and_episode_page() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("scores.csv"), "x\n").unwrap();
        std::fs::write(dir.path().join("index.html"), "old").unwrap();
        let episode = dir.path().join("episodes/t1-s2");
        std::fs::create_dir_all(&episode).unwrap();
        std::fs::write(episode.join("index.html"), "<html>").unwrap();
        let html = files(dir.path()).unwrap();
        assert!(html.contains("<a href=\"scores.csv\">"), "{html}");
        assert!(
            html.contains("<a href=\"episodes/t1-s2/index.html\">"),
            "{html}"
        );
        assert!(
            !html.contains("\"index.html\""),
            "the page does not list itself: {html}"
        );
    }
}
