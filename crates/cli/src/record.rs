//! `pedigree record`: episodes of one or more policies on one terrain,
//! written as `episode.json` and a self-contained `index.html` player.

use std::path::PathBuf;

use anyhow::{bail, Result};
use pedigree_proto::commands::RecordArgs;
use pedigree_viewer::{env_for, record, write_page, Policy};

/// `pedigree record`.
pub fn run(args: &RecordArgs) -> Result<()> {
    let base = crate::load_config(args.env.as_ref())?;
    let terrain = match (args.terrain, base.terrains.as_slice()) {
        (Some(t), _) => t,
        (None, [t]) if args.env.is_some() => *t,
        (None, _) => bail!("give --terrain, or an --env file that lists exactly one terrain"),
    };
    let cfg = env_for(&base, terrain, args.seed)?;
    let mut paths: Vec<&PathBuf> = args.checkpoint.iter().collect();
    paths.extend(&args.compare);
    if args.checkpoint.is_none() && args.compare.len() == 1 {
        bail!("--compare takes two or more checkpoints (or give one as CHECKPOINT)");
    }
    let policies: Vec<Policy> = if paths.is_empty() {
        vec![Policy::Zero]
    } else {
        paths
            .iter()
            .map(|p| Policy::load(p, &cfg, args.stochastic))
            .collect::<Result<_>>()?
    };
    tch::set_num_threads(1);
    let file = record(&cfg, &policies, args.seconds)?;
    let page = write_page(&args.out, &file)?;
    let e = &file.episodes[0];
    println!(
        "recorded {} episode(s) × {} frames ({} s) on {}; fetches {}, resets {} (non-finite {}) → {}",
        file.episodes.len(),
        e.frames,
        args.seconds,
        file.terrain.genome,
        file.episodes
            .iter()
            .map(|e| e.fetches.len().to_string())
            .collect::<Vec<_>>()
            .join("/"),
        file.episodes
            .iter()
            .map(|e| (e.resets.len() - 1).to_string())
            .collect::<Vec<_>>()
            .join("/"),
        file.episodes
            .iter()
            .map(|e| e.nan_resets.len().to_string())
            .collect::<Vec<_>>()
            .join("/"),
        page.display()
    );
    Ok(())
}
