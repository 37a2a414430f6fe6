//! `pedigree eval`: a checkpoint's terrain score d\* with its 95% interval,
//! by the ladder (default) or by a saturating curriculum run, for the policy
//! mean and for sampled actions; with `--all-checkpoints`, every checkpoint
//! of a run in turn (a table row each, JSON, a plot).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use pedigree_eval::scorer::{checked_ladder_plan, score_terrains};
use pedigree_learn::checkpoint;
use pedigree_learn::folder::{written_checkpoints, RunFolder};
use pedigree_proto::commands::{Actions, EvalArgs, Protocol};
use pedigree_proto::eval::{EvalAlongRun, EvalReport, LadderPlan, TerrainReport};
use pedigree_sim::ladder;
use pedigree_sim::VecEnv;
use tch::Device;

/// `pedigree eval`.
pub fn eval(args: &EvalArgs) -> Result<()> {
    let mut env_cfg = crate::load_config(args.env.as_ref())?;
    if !args.terrains.is_empty() {
        env_cfg.terrains = args.terrains.clone();
    } else if args.env.is_none() {
        bail!("give --terrains, or an --env file whose `terrains` to evaluate on");
    }
    let plan = checked_ladder_plan(args, &env_cfg)?;
    if args.protocol == Protocol::Saturate && (args.envs == 0 || args.patience == 0) {
        bail!("--envs and --patience must be at least 1");
    }
    if args.max_rounds == 0 {
        bail!("--max-rounds must be at least 1");
    }
    // Check the scoring config once, with the file named, before any work.
    for g in &env_cfg.terrains {
        ladder::scoring_config(&env_cfg, *g, 1, args.max_distance, args.seed)
            .validate()
            .map_err(|e| {
                e.in_file(
                    args.env
                        .as_deref()
                        .unwrap_or_else(|| std::path::Path::new("<eval>")),
                )
            })?;
    }
    let layout = VecEnv::layout_of(&env_cfg)?;
    let spec = pedigree_learn::EnvSpec::of_layout(&layout);
    tch::set_num_threads(1);
    let modes: &[bool] = match args.actions {
        Actions::Both => &[false, true],
        Actions::Mean => &[false],
        Actions::Sampled => &[true],
    };
    let score = |manifest: &Path| -> Result<EvalReport> {
        let loaded = checkpoint::load(manifest, &spec, Device::Cpu)
            .with_context(|| format!("checkpoint {}", manifest.display()))?;
        Ok(EvalReport {
            terrains: score_terrains(args, &env_cfg, &plan, &loaded.policy, modes)?,
            checkpoint: loaded.path,
            iteration: loaded.manifest.provenance.iteration,
            protocol: args.protocol,
            ladder: plan.clone(),
        })
    };
    if args.all_checkpoints {
        return eval_along(args, &plan, score);
    }
    let report = score(&args.checkpoint)?;
    if args.json {
        return write_json(args, &report);
    }
    let what = format!(
        "{} (iteration {})",
        report.checkpoint.display(),
        report.iteration
    );
    print_header(args, &what, &plan);
    print_rows(&report.terrains, None);
    Ok(())
}

/// Prints `value` as JSON, or writes it to `--out` atomically.
fn write_json(args: &EvalArgs, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    match &args.out {
        Some(path) => checkpoint::write_atomic(path, text.as_bytes())?,
        None => println!("{text}"),
    }
    Ok(())
}

/// The checkpoints folder `--all-checkpoints` reads: the one given, or the
/// `checkpoints/` of the run folder given.
fn checkpoints_folder(path: &Path) -> Result<PathBuf> {
    if !path.is_dir() {
        bail!(
            "--all-checkpoints: {} is not a folder (give the run's checkpoints folder, or the run folder)",
            path.display()
        );
    }
    let inner = RunFolder::new(path).checkpoints();
    Ok(if inner.is_dir() {
        inner
    } else {
        path.to_path_buf()
    })
}

/// The written checkpoints `--every` keeps: those at a multiple of it,
/// and the last one always.
fn every_nth(written: Vec<(u64, PathBuf)>, every: u64) -> Vec<(u64, PathBuf)> {
    let last = written.last().map(|w| w.0);
    written
        .into_iter()
        .filter(|(i, _)| i % every.max(1) == 0 || Some(*i) == last)
        .collect()
}

/// `pedigree eval --all-checkpoints`: `score` applied to each checkpoint
/// the run wrote, oldest first, one progress line each on stderr.
fn eval_along(
    args: &EvalArgs,
    plan: &LadderPlan,
    score: impl Fn(&Path) -> Result<EvalReport>,
) -> Result<()> {
    let dir = checkpoints_folder(&args.checkpoint)?;
    let written = written_checkpoints(&dir)
        .with_context(|| format!("listing the checkpoints of {}", dir.display()))?;
    if written.is_empty() {
        bail!("{}: no checkpoint written there", dir.display());
    }
    let chosen = every_nth(written, args.every);
    let mut along = EvalAlongRun {
        checkpoints: dir,
        reports: Vec::with_capacity(chosen.len()),
    };
    for (k, (iteration, manifest)) in chosen.iter().enumerate() {
        eprintln!(
            "eval: checkpoint {}/{} (iteration {iteration})",
            k + 1,
            chosen.len()
        );
        let report = score(manifest)?;
        if !args.json {
            if k == 0 {
                let what = format!(
                    "{}: {} checkpoint(s), iterations {}–{}",
                    along.checkpoints.display(),
                    chosen.len(),
                    chosen[0].0,
                    chosen[chosen.len() - 1].0
                );
                print_header(args, &what, plan);
            }
            print_rows(&report.terrains, Some(*iteration));
        }
        along.reports.push(report);
    }
    if let Some(png) = &args.plot {
        pedigree_report::along::along_png(&along, png)?;
        eprintln!("eval: plot → {}", png.display());
    }
    if args.json {
        write_json(args, &along)?;
    }
    Ok(())
}

/// What was scored (`what`) and how, and the columns' names.
fn print_header(args: &EvalArgs, what: &str, plan: &LadderPlan) {
    match args.protocol {
        Protocol::Ladder => println!(
            "{what}: ladder, {} rungs {:.1}–{:.1} m × {} envs, one episode each; d* = where P(fetch) crosses ½, 95% interval",
            plan.rungs, plan.min, plan.max, plan.envs_per_rung
        ),
        Protocol::Saturate => println!(
            "{what}: saturate, {} envs, curriculum up to {:.1} m until the median d stops rising ({} rounds)",
            args.envs, args.max_distance, args.patience
        ),
    }
    let iteration = if args.all_checkpoints {
        format!("{:>9} ", "iteration")
    } else {
        String::new()
    };
    println!(
        "{iteration}{:<24} {:>8} {:<26} {:>10} {:>10} {:<26}",
        "terrain", "actions", "d* (m) [95%]", "treats/ep", "return", "sampled d* (m) [95%]"
    );
}

/// One row per terrain; with `iteration` (along a run) that column first
/// and no per-rung detail (the JSON has it).
fn print_rows(reports: &[TerrainReport], iteration: Option<u64>) {
    for r in reports {
        let h = &r.headline;
        let first = iteration.map_or_else(String::new, |i| format!("{i:>9} "));
        println!(
            "{first}{:<24} {:>8} {:<26} {:>10.2} {:>10} {:<26}",
            h.terrain,
            h.actions,
            h.score.to_string(),
            h.treats_per_episode,
            h.mean_return
                .map_or_else(|| "–".to_string(), |x| format!("{x:.1}")),
            h.sampled.map_or_else(|| "–".to_string(), |s| s.to_string())
        );
        if iteration.is_some() {
            continue;
        }
        if let Some(l) = &r.ladder_mean {
            let curve: Vec<String> = l
                .curve
                .iter()
                .map(|p| format!("{:.1}:{}/{}", p.distance, p.successes, p.episodes))
                .collect();
            println!("    success by rung (mean): {}", curve.join(" "));
            println!("    episodes ended (mean): {}", l.ends);
        }
        if let Some(l) = &r.ladder_sampled {
            println!("    episodes ended (sampled): {}", l.ends);
        }
        if let Some(s) = &r.saturate_mean {
            let m: Vec<String> = s
                .median_by_round
                .iter()
                .map(|x| format!("{x:.1}"))
                .collect();
            println!("    median d by round (mean): {}", m.join(" "));
            println!("    episodes ended (mean): {}", s.ends);
        }
        if let Some(s) = &r.saturate_sampled {
            println!("    episodes ended (sampled): {}", s.ends);
        }
    }
}
