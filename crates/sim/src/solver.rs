//! `[physics] pgs_iterations = "auto"` (the default) made a number, per
//! robot. Impulse joints at 8 PGS iterations are what the pup needs and the
//! fastest setting, but heavier-bodied stock robots (the Mini Cheetah, the
//! Laikago) fold their legs at 8 and stand at 16. No cheap property of a
//! URDF told them apart (leg-to-base mass ratios overlap), so the choice is
//! made by the stand check itself: the fewest iterations with which the
//! robot holds its default pose for [`CHECK_SECONDS`] on flat ground. The
//! embedded pup is not checked (8, measured and tested), so its envs start
//! as fast as before.
//!
//! A choice is made once per process (a memo) and kept on disk between
//! processes (`$PEDIGREE_CACHE_DIR`, else `$XDG_CACHE_HOME/pedigree`, else
//! `~/.cache/pedigree`), keyed by the robot's config, its URDF folder's
//! files and this binary: every sim actor of a job used to run the 1–4 s
//! check itself.

use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use pedigree_proto::{EnvConfig, PgsIterations};

use crate::disk_cache;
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
    resolve_with_cache(cfg, disk_cache::dir().as_deref())
}

/// [`resolve`] keeping its choices in the folder `cache` (none: not kept
/// between processes) instead of [`disk_cache::dir`].
pub fn resolve_with_cache(
    cfg: &EnvConfig,
    cache: Option<&Path>,
) -> Result<(EnvConfig, Option<SolverChoice>), SimError> {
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
            let (c, cached) = choice_on_disk(cfg, cache, || choose(cfg))?;
            let robot = cfg
                .robot
                .urdf
                .as_ref()
                .and_then(|p| p.file_name())
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let source = match cached {
                Some(path) => format!("checked before, kept in {}", path.display()),
                None => "set `[physics] pgs_iterations` to skip this check".into(),
            };
            eprintln!(
                "physics: pgs_iterations \"auto\" is {} for {robot}: {} ({source})",
                c.pgs_iterations, c.why
            );
            memo().lock().expect("memo lock").insert(key, c.clone());
            c
        }
    };
    out.physics.pgs_iterations = PgsIterations::Count(choice.pgs_iterations);
    Ok((out, Some(choice)))
}

/// The env the choice is made in: `cfg`'s robot, physics and the task's
/// termination rules, on the default map and task otherwise. The choice
/// must not depend on anything else (an evaluation's larger map changed
/// the Laikago's marginal verdict at 8), or one job's training and scoring
/// would step with different solvers.
fn check_config(cfg: &EnvConfig) -> EnvConfig {
    let mut c = EnvConfig {
        robot: cfg.robot.clone(),
        physics: cfg.physics.clone(),
        ..EnvConfig::default()
    };
    c.task.max_tilt_deg = cfg.task.max_tilt_deg;
    c.task.min_link_height = cfg.task.min_link_height;
    c
}

/// Memo key: everything [`check_config`] keeps.
fn memo_key(cfg: &EnvConfig) -> String {
    let c = check_config(cfg);
    format!("{:?}|{:?}|{:?}", c.robot, c.physics, c.task)
}

/// The disk key: the memo key, every file of the URDF's folder (path,
/// size, modification time: its meshes live there) and this binary's
/// (a rebuilt physics decides again).
fn disk_key(cfg: &EnvConfig) -> u64 {
    let mut h = std::hash::DefaultHasher::new();
    memo_key(cfg).hash(&mut h);
    disk_cache::stamp_binary(&mut h);
    if let Some(folder) = cfg.robot.urdf.as_deref().and_then(Path::parent) {
        let mut files = Vec::new();
        let mut todo = vec![(folder.to_path_buf(), 0)];
        // A robot's folder, not a disk: a few levels, a few thousand files.
        while let Some((dir, depth)) = todo.pop() {
            let Ok(entries) = std::fs::read_dir(&dir) else {
                continue;
            };
            for e in entries.flatten().take(4096) {
                let p = e.path();
                match e.file_type() {
                    Ok(t) if t.is_dir() && depth < 4 => todo.push((p, depth + 1)),
                    Ok(t) if t.is_file() => files.push(p),
                    _ => {}
                }
            }
        }
        files.sort();
        for f in files.iter().take(4096) {
            disk_cache::stamp(f, &mut h);
        }
    }
    h.finish()
}

/// `cfg`'s choice from the cache in `dir` (and the file it came from), or
/// `compute`d and kept there. A cache that cannot be read or written is
/// passed over: it only saves time.
fn choice_on_disk(
    cfg: &EnvConfig,
    dir: Option<&Path>,
    compute: impl FnOnce() -> Result<SolverChoice, SimError>,
) -> Result<(SolverChoice, Option<PathBuf>), SimError> {
    let file = dir.map(|d| d.join(format!("solver-{:016x}.txt", disk_key(cfg))));
    if let Some(f) = &file {
        if let Some(c) = std::fs::read_to_string(f)
            .ok()
            .as_deref()
            .and_then(parse_kept)
        {
            return Ok((c, file));
        }
    }
    let c = compute()?;
    if let Some(f) = &file {
        let text = format!("{}\n{}\n", c.pgs_iterations, c.why);
        disk_cache::write_atomically(f, text.as_bytes());
    }
    Ok((c, None))
}

/// A kept choice: its count (one of [`CANDIDATES`]) on the first line,
/// the reason on the second.
fn parse_kept(text: &str) -> Option<SolverChoice> {
    let (count, why) = text.split_once('\n')?;
    let pgs_iterations: u32 = count.trim().parse().ok()?;
    let why = why.trim_end_matches('\n');
    (CANDIDATES.contains(&pgs_iterations) && !why.is_empty() && !why.contains('\n')).then(|| {
        SolverChoice {
            pgs_iterations,
            why: why.to_string(),
        }
    })
}

/// Tries [`CANDIDATES`] in order; the first that stands wins. When none
/// does, the fewest is kept (more iterations did not help, so the cause is
/// elsewhere: `pedigree robot check` says what).
fn choose(cfg: &EnvConfig) -> Result<SolverChoice, SimError> {
    let base = check_config(cfg);
    let mut tried = Vec::new();
    for n in CANDIDATES {
        let mut c = base.clone();
        c.physics.pgs_iterations = PgsIterations::Count(n);
        let r = stand_check(&c, CHECK_SECONDS)?;
        if r.verdict == StandVerdict::Stands {
            let stands = format!("at {n} it stands ({CHECK_SECONDS} s holding its default pose)");
            tried.push(stands);
            return Ok(SolverChoice {
                pgs_iterations: n,
                why: tried.join("; "),
            });
        }
        tried.push(format!("at {n} it {}", r.verdict.name()));
    }
    Ok(SolverChoice {
        pgs_iterations: CANDIDATES[0],
        why: format!(
            "{}: more iterations do not help, so the fastest is kept (`pedigree robot check` gives the likely fix)",
            tried.join("; ")
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_choice_ignores_what_does_not_touch_the_robot() {
        let mut cfg = EnvConfig::default();
        cfg.robot.urdf = Some("a1.urdf".into());
        let mut scoring = cfg.clone();
        scoring.map.size = 90.0;
        scoring.task.episode_s = 40.0;
        scoring.num_envs = 128;
        scoring.seed = 7;
        assert_eq!(memo_key(&cfg), memo_key(&scoring));
        let mut stiffer = cfg.clone();
        stiffer.robot.kp = 80.0;
        assert_ne!(memo_key(&cfg), memo_key(&stiffer));
        let mut strict = cfg.clone();
        strict.task.min_link_height = 0.1;
        assert_ne!(memo_key(&cfg), memo_key(&strict));
    }

    #[test]
    fn a_choice_is_kept_on_disk_and_checked_again_when_the_robot_changes() {
        let robot = tempfile::tempdir().unwrap();
        let cache = tempfile::tempdir().unwrap();
        let urdf = robot.path().join("r.urdf");
        std::fs::write(&urdf, "<robot/>").unwrap();
        let mut cfg = EnvConfig::default();
        cfg.robot.urdf = Some(urdf.clone());
        let checks = std::cell::Cell::new(0);
        let check = || {
            checks.set(checks.get() + 1);
            Ok(SolverChoice {
                pgs_iterations: 16,
                why: "at 8 it folds; at 16 it stands".into(),
            })
        };
        let (first, from) = choice_on_disk(&cfg, Some(cache.path()), check).unwrap();
        assert!(from.is_none());
        let (again, from) = choice_on_disk(&cfg, Some(cache.path()), check).unwrap();
        assert_eq!((again, checks.get()), (first.clone(), 1));
        assert!(from.unwrap().starts_with(cache.path()));
        // A mesh beside the URDF changes: checked again.
        std::fs::create_dir(robot.path().join("meshes")).unwrap();
        std::fs::write(robot.path().join("meshes/leg.stl"), "solid").unwrap();
        choice_on_disk(&cfg, Some(cache.path()), check).unwrap();
        assert_eq!(checks.get(), 2);
        // No cache folder: checked every time, nothing fails.
        choice_on_disk(&cfg, None, check).unwrap();
        assert_eq!(checks.get(), 3);
    }

    #[test]
    fn a_kept_choice_that_is_not_one_is_passed_over() {
        assert_eq!(
            parse_kept("16\nat 16 it stands\n"),
            Some(SolverChoice {
                pgs_iterations: 16,
                why: "at 16 it stands".into()
            })
        );
        for bad in ["", "16", "12\nwhy\n", "x\nwhy\n", "8\n\n", "8\na\nb\n"] {
            assert_eq!(parse_kept(bad), None, "{bad:?}");
        }
    }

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
