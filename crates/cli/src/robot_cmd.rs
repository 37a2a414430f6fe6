//! `pedigree robot check`: what a robot is (joints, limits, masses, feet)
//! and whether it stands on flat ground holding its default pose.

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Args;
use pedigree_sim::stand::find_fix;
use pedigree_sim::{stand_check, RobotModel, StandVerdict};

/// `pedigree robot check` arguments.
#[derive(Args, Debug)]
pub struct CheckArgs {
    /// Env config TOML whose `[robot]` and `[physics]` to check (default:
    /// the embedded pup).
    pub config: Option<PathBuf>,
    /// Seconds to hold the default pose.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f32,
    /// Print the report as JSON instead of tables.
    #[arg(long)]
    pub json: bool,
}

/// Loads the robot, prints what it is, holds its pose; exits non-zero when
/// it does not stand.
pub fn check(args: &CheckArgs) -> Result<()> {
    if !(args.seconds > 0.0 && args.seconds <= 3600.0) {
        bail!("--seconds must be in (0, 3600], not {}", args.seconds);
    }
    let given = crate::load_config(args.config.as_ref())?;
    // `pgs_iterations = "auto"` as the env would choose it, so the check
    // and its fixes start from the count training would use.
    let (cfg, auto) = pedigree_sim::solver::resolve(&given)?;
    let model = RobotModel::load(&cfg.robot, cfg.physics.friction)?;
    let report = stand_check(&cfg, args.seconds)?;
    // A fix is only suggested once it has been seen to work.
    let fix = match report.verdict {
        StandVerdict::Stands => None,
        _ => find_fix(&cfg, args.seconds)?,
    };
    let advice = match (&fix, &report.hint) {
        (Some((what, fixed)), _) => Some(format!(
            "with {what} it stands (tried: base {:.3} m at the end, tilt up to {:.1}°)",
            fixed.end_height, fixed.max_tilt_deg
        )),
        (None, Some(hint)) => Some(format!(
            "{hint} (a stiffer solver, multibody joints and kp, kd up to 3× were tried; none made it stand)"
        )),
        (None, None) => None,
    };
    if args.json {
        let fix = fix
            .as_ref()
            .map(|(what, r)| serde_json::json!({ "change": what, "stand": r }));
        let auto = auto
            .as_ref()
            .map(|c| serde_json::json!({ "pgs_iterations": c.pgs_iterations, "why": c.why }));
        let out = serde_json::json!({ "stand": report, "fix": fix, "auto_solver": auto });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        let name = cfg
            .robot
            .urdf
            .as_ref()
            .map_or("the embedded pup".to_string(), |p| p.display().to_string());
        println!(
            "robot {name}: {:.2} kg, {} actuated joints",
            model.mass,
            model.num_joints()
        );
        for w in &model.warnings {
            println!("  warning: {w}");
        }
        println!(
            "\n{:<24} {:>8} {:>8} {:>8} {:>9} {:>13}",
            "joint", "lower", "upper", "q0", "effort", "velocity"
        );
        for j in &model.joints {
            let velocity = j
                .velocity
                .map_or("no limit".to_string(), |v| format!("{v:.1} rad/s"));
            println!(
                "{:<24} {:>8.3} {:>8.3} {:>8.3} {:>7.1} N·m {:>13}",
                j.name, j.lower, j.upper, j.default_pos, j.effort, velocity
            );
        }
        let feet = model.feet();
        let knees = model.kneeling_links();
        println!("\n{:<24} {:>8}  collides", "link", "mass kg");
        for l in model.colliding_links() {
            println!(
                "{:<24} {:>8.3}  {}",
                model.link_name(l),
                model.link_mass(l),
                if l == model.root_link() {
                    "base"
                } else if feet.contains(&l) {
                    "foot"
                } else if knees.contains(&l) && cfg.task.min_link_height > 0.0 {
                    "its frame within task.min_link_height of the ground ends an episode"
                } else {
                    "yes"
                }
            );
        }
        let names = |links: &[usize]| -> String {
            let n: Vec<&str> = links.iter().map(|&l| model.link_name(l)).collect();
            if n.is_empty() {
                "none".into()
            } else {
                n.join(", ")
            }
        };
        let (feet_given, knees_given) = model.described();
        println!(
            "feet: {} ({})",
            names(&feet),
            if feet_given {
                "`[robot] feet`"
            } else {
                "guessed: the lowest colliding leaves; `[robot] feet = [...]` names them"
            }
        );
        println!(
            "knees: {} ({})",
            names(&knees),
            if knees_given {
                "`[robot] knees`"
            } else {
                "guessed: every other colliding link but the base; `[robot] knees = [...]` names them"
            }
        );
        println!(
            "penalised on the ground: {} ({})",
            names(&model.penalised_links()),
            if model.config.penalised.is_empty() {
                "`[robot] penalised = [...]` names links whose contact costs `task.reward.link_contact` per second".to_string()
            } else {
                format!(
                    "`task.reward.link_contact` = {} per second each",
                    cfg.task.reward.link_contact
                )
            }
        );
        let r = &report;
        println!(
            "\nheld the default pose for {:.1} s on flat ground (kp {}, kd {}, {:?} joints, {} PGS iterations{}):",
            r.seconds,
            cfg.robot.kp,
            cfg.robot.kd,
            cfg.physics.joint_model,
            cfg.physics.pgs_iterations,
            if auto.is_some() { ", chosen by \"auto\"" } else { "" }
        );
        println!(
            "  base height {:.3} m at start, {:.3} m lowest, {:.3} m at the end; tilt up to {:.1}°",
            r.start_height, r.min_height, r.end_height, r.max_tilt_deg
        );
        println!(
            "  largest joint error at the end {:.3} rad (`{}`); {} early ending(s) ({} on a knee), {} non-finite reset(s)",
            r.max_joint_error.1, r.max_joint_error.0, r.terminations, r.knee_endings, r.nan_resets
        );
        for c in &r.contacts {
            println!(
                "  `{}` on the ground {:.0}% of the time{}",
                c.link,
                100.0 * c.fraction,
                if c.foot { "" } else { " (not a foot)" }
            );
        }
        if !r.kneeling.is_empty() {
            println!(
                "  knees on the ground (their frames): {}",
                r.kneeling.join(", ")
            );
        }
        println!("verdict: it {}", r.verdict.name());
        if let Some(a) = &advice {
            println!("try: {a}");
        }
    }
    if report.verdict != StandVerdict::Stands {
        bail!(
            "the robot {} holding its default pose{}",
            report.verdict.name(),
            advice.map_or(String::new(), |a| format!(": {a}"))
        );
    }
    Ok(())
}
