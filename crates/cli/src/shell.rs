//! `pedigree completions` and `pedigree man`: generated from the clap
//! structs that parse the command line, so they cannot drift from it.

use std::path::Path;

use anyhow::{Context, Result};
use clap::CommandFactory;

/// Prints the completion script for `shell` to stdout.
pub fn completions(shell: clap_complete::Shell) -> Result<()> {
    let mut cmd = crate::Cli::command();
    clap_complete::generate(shell, &mut cmd, "pedigree", &mut std::io::stdout());
    Ok(())
}

/// Writes one man page per command into `out`: `pedigree.1`,
/// `pedigree-evolve.1`, `pedigree-bench-sim.1`, …
pub fn man(out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
    clap_mangen::generate_to(crate::Cli::command(), out)
        .with_context(|| format!("writing man pages into {}", out.display()))?;
    let pages = std::fs::read_dir(out)
        .with_context(|| out.display().to_string())?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "1"))
        .count();
    println!(
        "{pages} man pages in {} (read one with `man -l {}`)",
        out.display(),
        out.join("pedigree.1").display()
    );
    Ok(())
}
