//! The player page: the template with the bundled player and the episode
//! inlined.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use pedigree_learn::checkpoint;

use crate::format::EpisodeFile;

/// The page template (from web/src) and the bundled player (build.rs).
const TEMPLATE: &str = include_str!("../web/src/template.html");
pub(crate) const VIEWER_JS: &str = include_str!(concat!(env!("OUT_DIR"), "/viewer.js"));
pub(crate) const JS_SLOT: &str = "__PEDIGREE_VIEWER_JS__";
pub(crate) const JSON_SLOT: &str = "__PEDIGREE_EPISODE_JSON__";

/// `index.html` for a recording: the template with the player and the
/// episode inlined. Every `<` of the JSON becomes `\u003c` (it occurs only
/// inside strings, where the escape means the same), so no label can end
/// or open the script element it sits in.
pub fn page_html(file: &EpisodeFile) -> Result<String> {
    let json = serde_json::to_string(file)?.replace('<', "\\u003c");
    let mut slots = Vec::new();
    for (slot, text) in [(JS_SLOT, VIEWER_JS), (JSON_SLOT, json.as_str())] {
        let at: Vec<usize> = TEMPLATE.match_indices(slot).map(|m| m.0).collect();
        if at.len() != 1 {
            bail!(
                "the page template holds {slot} {} times, not once",
                at.len()
            );
        }
        slots.push((at[0], slot.len(), text));
    }
    slots.sort_by_key(|s| s.0);
    // One pass over the template: nothing inserted is searched again.
    let mut html = String::with_capacity(TEMPLATE.len() + VIEWER_JS.len() + json.len());
    let mut from = 0;
    for (at, len, text) in slots {
        html.push_str(&TEMPLATE[from..at]);
        html.push_str(text);
        from = at + len;
    }
    html.push_str(&TEMPLATE[from..]);
    Ok(html)
}

/// Writes `dir/episode.json` and `dir/index.html`; returns the page's path.
pub fn write_page(dir: &Path, file: &EpisodeFile) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let json = dir.join("episode.json");
    checkpoint::write_atomic(&json, serde_json::to_string(file)?.as_bytes())?;
    let page = dir.join("index.html");
    checkpoint::write_atomic(&page, page_html(file)?.as_bytes())?;
    Ok(page)
}
