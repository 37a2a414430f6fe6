//! `pedigree terrain render`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use pedigree_proto::TerrainGenome;
use pedigree_sim::{generate, render};

/// Writes `<out>/<kind>_<difficulty>_<seed>.png` for each genome.
pub fn render(
    genomes: &[TerrainGenome],
    out: &Path,
    ring: Option<f32>,
    px: usize,
    config: Option<&PathBuf>,
) -> Result<()> {
    let cfg = crate::load_config(config)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let ring = ring.unwrap_or(cfg.task.curriculum.d_init);
    for g in genomes {
        let map = generate(g, &cfg.map);
        let path = out.join(format!("{}_{}_{}.png", g.kind.name(), g.difficulty, g.seed));
        render::render(&map, ring, px).write_png(&path)?;
        let (lo, hi) = map.range();
        println!(
            "{g}: {}×{} heights, {lo:.2}..{hi:.2} m → {}",
            map.points_per_side(),
            map.points_per_side(),
            path.display()
        );
    }
    Ok(())
}
