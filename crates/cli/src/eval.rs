//! `pedigree eval`: a checkpoint's terrain score d\* with its 95% interval,
//! by the ladder (default) or by a saturating curriculum run, for the policy
//! mean and for sampled actions.

use anyhow::{bail, Context, Result};
use pedigree_eval::scorer::{checked_ladder_plan, score_terrains};
use pedigree_learn::checkpoint;
use pedigree_proto::commands::{Actions, EvalArgs, Protocol};
use pedigree_proto::eval::{EvalReport, LadderPlan, TerrainReport};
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
    let loaded = checkpoint::load(&args.checkpoint, &spec, Device::Cpu)
        .with_context(|| format!("checkpoint {}", args.checkpoint.display()))?;
    tch::set_num_threads(1);
    let modes: &[bool] = match args.actions {
        Actions::Both => &[false, true],
        Actions::Mean => &[false],
        Actions::Sampled => &[true],
    };
    let reports = score_terrains(args, &env_cfg, &plan, &loaded.policy, modes)?;
    if args.json {
        let text = serde_json::to_string_pretty(&EvalReport {
            checkpoint: loaded.path.clone(),
            iteration: loaded.manifest.provenance.iteration,
            protocol: args.protocol,
            ladder: plan,
            terrains: reports,
        })?;
        match &args.out {
            Some(path) => checkpoint::write_atomic(path, text.as_bytes())?,
            None => println!("{text}"),
        }
        return Ok(());
    }
    print_table(args, &loaded, &plan, &reports);
    Ok(())
}

fn print_table(
    args: &EvalArgs,
    loaded: &checkpoint::Loaded,
    plan: &LadderPlan,
    reports: &[TerrainReport],
) {
    match args.protocol {
        Protocol::Ladder => println!(
            "{} (iteration {}): ladder, {} rungs {:.1}–{:.1} m × {} envs, one episode each; d* = where P(fetch) crosses ½, 95% interval",
            loaded.path.display(),
            loaded.manifest.provenance.iteration,
            plan.rungs,
            plan.min,
            plan.max,
            plan.envs_per_rung
        ),
        Protocol::Saturate => println!(
            "{} (iteration {}): saturate, {} envs, curriculum up to {:.1} m until the median d stops rising ({} rounds)",
            loaded.path.display(),
            loaded.manifest.provenance.iteration,
            args.envs,
            args.max_distance,
            args.patience
        ),
    }
    println!(
        "{:<24} {:>8} {:<26} {:>10} {:>10} {:<26}",
        "terrain", "actions", "d* (m) [95%]", "treats/ep", "return", "sampled d* (m) [95%]"
    );
    for r in reports {
        let h = &r.headline;
        println!(
            "{:<24} {:>8} {:<26} {:>10.2} {:>10} {:<26}",
            h.terrain,
            h.actions,
            h.score.to_string(),
            h.treats_per_episode,
            h.mean_return
                .map_or_else(|| "–".to_string(), |x| format!("{x:.1}")),
            h.sampled.map_or_else(|| "–".to_string(), |s| s.to_string())
        );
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
