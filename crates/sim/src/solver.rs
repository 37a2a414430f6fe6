//! `[physics] pgs_iterations = "auto"` (the default) made a number, per
//! robot. Impulse joints at 8 PGS iterations are what the pup needs and the
//! fastest setting, but heavier-bodied stock robots (the Mini Cheetah, the
//! Laikago) fold their legs at 8 and stand at 16. No cheap property of a
//! URDF told them apart (leg-to-base mass ratios overlap), so the choice is
//! made by the stand check itself: the fewest iterations with which the
//! robot holds its default pose for [`CHECK_SECONDS`] on flat ground. The
//! embedded pup is not checked (8, measured and tested), so its envs start
//! as fast as before.

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use pedigree_proto::{EnvConfig, PgsIterations};

use crate::error::SimError;
use crate::stand::{stand_check, StandVerdict};

/// The counts `"auto"` tries, fewest (fastest) first.
pub const CANDIDATES: [u32; 3] = [8, 16, 32];

/// Seconds each candidate holds the pose. Shorter checks missed the Mini
/// Cheetah's knees folding (they reach the ground after ~10 s at 8).
pub const CHECK_SECONDS: f32 = 20.0;

/// What `"auto"` came to for one robot.
#[derive(Debug, Clone, PartialEq)]
pub struct SolverChoice {
    /// The count chosen.
    pub pgs_iterations: u32,
    /// Why, in a sentence (what the fewer did, that this one stands).
    pub why: String,
}

/// Choices made in this process, by everything the stand check depends on,
/// so each robot is checked once per process however many envs it builds.
fn memo() -> &'static Mutex<HashMap<String, SolverChoice>> {
    static MEMO: OnceLock<Mutex<HashMap<String, SolverChoice>>> = OnceLock::new();
    MEMO.get_or_init(Default::default)
}

/// `cfg` with `pgs_iterations` a count, and the choice when `"auto"` was
/// decided by a stand check (`None` for a count given, and for the pup).
/// The first choice for a robot in a process is printed to stderr.
pub fn resolve(cfg: &EnvConfig) -> Result<(EnvConfig, Option<SolverChoice>), SimError> {
    let mut out = cfg.clone();
    if cfg.physics.pgs_iterations != PgsIterations::Auto {
        return Ok((out, None));
    }
    if cfg.robot.urdf.is_none() {
        out.physics.pgs_iterations = PgsIterations::Count(PgsIterations::PUP);
        return Ok((out, None));
    }
    let key = memo_key(cfg);
    let known = memo().lock().expect("memo lock").get(&key).cloned();
    let choice = match known {
        Some(c) => c,
        None => {
            let c = choose(cfg)?;
            let robot = cfg
                .robot
                .urdf
                .as_ref()
                .and_then(|p| p.file_name())
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            eprintln!(
                "physics: pgs_iterations \"auto\" is {} for {robot}: {} (set `[physics] pgs_iterations` to skip this check)",
                c.pgs_iterations, c.why
            );
            memo().lock().expect("memo lock").insert(key, c.clone());
            c
        }
    };
    out.physics.pgs_iterations = PgsIterations::Count(choice.pgs_iterations);
    Ok((out, Some(choice)))
}

/// The stand check depends on the robot, the physics and the task, not on
/// the terrains, env count or seed.
fn memo_key(cfg: &EnvConfig) -> String {
    format!("{:?}|{:?}|{:?}", cfg.robot, cfg.physics, cfg.task)
}

/// Tries [`CANDIDATES`] in order; the first that stands wins. When none
/// does, the fewest is kept (more iterations did not help, so the cause is
/// elsewhere: `pedigree robot check` says what).
fn choose(cfg: &EnvConfig) -> Result<SolverChoice, SimError> {
    let mut failed = Vec::new();
    for n in CANDIDATES {
        let mut c = cfg.clone();
        c.physics.pgs_iterations = PgsIterations::Count(n);
        let r = stand_check(&c, CHECK_SECONDS)?;
        if r.verdict == StandVerdict::Stands {
            let stands = format!("at {n} it stands ({CHECK_SECONDS} s holding its default pose)");
            failed.push(stands);
            return Ok(SolverChoice {
                pgs_iterations: n,
                why: failed.join("; "),
            });
        }
        failed.push(format!("at {n} it {}", r.verdict.name()));
    }
    Ok(SolverChoice {
        pgs_iterations: CANDIDATES[0],
        why: format!(
            "{}: more iterations do not help, so the fastest is kept (`pedigree robot check` gives the likely fix)",
            failed.join("; ")
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pup_is_not_checked_and_a_count_given_is_kept() {
        let (cfg, choice) = resolve(&EnvConfig::default()).unwrap();
        assert_eq!(cfg.physics.pgs_iterations, PgsIterations::Count(8));
        assert!(choice.is_none());
        let mut given = EnvConfig::default();
        given.physics.pgs_iterations = PgsIterations::Count(12);
        let (cfg, choice) = resolve(&given).unwrap();
        assert_eq!(cfg.physics.pgs_iterations, PgsIterations::Count(12));
        assert!(choice.is_none());
    }
}
