//! Does the robot stand? One env on flat ground holds the default pose
//! (zero actions) for a while; [`stand_check`] reports base height, tilt,
//! joint errors, which links touch the ground and how often the episode
//! ended, with a verdict and, when it fails, the likely fix. It is what a
//! user runs first with a new URDF (`pedigree robot check`).

use pedigree_proto::{EnvConfig, JointModel, PgsIterations, TerrainGenome, TerrainKind};

use crate::error::SimError;
use crate::vec_env::VecEnv;

/// What holding the default pose came to.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StandReport {
    /// Seconds simulated.
    pub seconds: f32,
    /// Base height above the ground at the first policy step, m.
    pub start_height: f32,
    /// Lowest base height above the ground, m.
    pub min_height: f32,
    /// Base height above the ground at the end, m.
    pub end_height: f32,
    /// Largest tilt of the base from upright, degrees.
    pub max_tilt_deg: f32,
    /// Largest |q − q0| at the end, rad, and its joint.
    pub max_joint_error: (String, f32),
    /// Episodes that ended early (fall, tilt, base contact, a knee down)
    /// and resets for a non-finite state.
    pub terminations: u64,
    /// Of those, endings for a knee down (`task.min_link_height`).
    pub knee_endings: u64,
    /// Of those, resets for a non-finite state.
    pub nan_resets: u64,
    /// Every link that touched the ground, with the fraction of steps it
    /// did and whether it is a likely foot.
    pub contacts: Vec<LinkContact>,
    /// Knees ([`crate::RobotModel::kneeling_links`]) whose frame came within the
    /// clearance (`task.min_link_height`, else [`KNEEL_CLEARANCE`]) of the
    /// ground and ended an episode, or stayed there most of the check.
    pub kneeling: Vec<String>,
    /// The verdict.
    pub verdict: StandVerdict,
    /// What to try when it did not stand.
    pub hint: Option<String>,
}

/// A link frame, not a foot's, this close to the ground (m) rests on it:
/// a knee or a hip rather than a shin whose shape reaches the toe.
pub const KNEEL_CLEARANCE: f32 = 0.05;

/// One link's ground contact over the check.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LinkContact {
    /// URDF link name.
    pub link: String,
    /// Fraction of policy steps in contact.
    pub fraction: f32,
    /// A leaf of the kinematic tree (a likely foot).
    pub foot: bool,
}

/// Whether the robot stood.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum StandVerdict {
    /// No early ending, only feet on the ground, the base at least half
    /// its start height.
    Stands,
    /// No fall, but the frame of a link that is not a foot (a knee) came
    /// down to the ground, or the base sank below half its start height.
    Kneels,
    /// An episode ended early other than on a knee: it fell, tilted over
    /// or touched down with its base.
    Falls,
}

impl StandVerdict {
    /// Lower-case name, as printed.
    pub fn name(self) -> &'static str {
        match self {
            StandVerdict::Stands => "stands",
            StandVerdict::Kneels => "kneels",
            StandVerdict::Falls => "falls",
        }
    }
}

/// Holds the default pose of `cfg`'s robot for `seconds` on flat ground
/// (one env, the config's physics and controller, zero actions).
pub fn stand_check(cfg: &EnvConfig, seconds: f32) -> Result<StandReport, SimError> {
    let mut cfg = cfg.clone();
    cfg.num_envs = 1;
    cfg.physics.pups_per_world = 1;
    cfg.terrains = vec![TerrainGenome::new(TerrainKind::Flat, 0.0, 0)];
    // Only a fall may end the episode, not its time limit (within the
    // longest episode the config allows).
    cfg.task.episode_s = cfg.task.episode_s.max(seconds + 1.0).min(3600.0);
    let env_cfg_clearance = cfg.task.min_link_height;
    let mut vec = VecEnv::new(cfg)?;
    // As built: `pgs_iterations = "auto"` is a count now.
    let physics = vec.config().physics.clone();
    let model = vec.robot().clone();
    let steps = (seconds / (physics.dt * physics.decimation as f32))
        .ceil()
        .max(1.0) as usize;
    let feet = model.feet();
    // The links whose frames end an episode near the ground, as the env has them.
    let knees = model.kneeling_links();
    let root = model.root_link();
    let mut touching = vec![0usize; model.links.len()];
    let mut low = vec![0usize; model.links.len()];
    let mut obs = vec![0.0f32; vec.obs_dim()];
    let action = vec![0.0f32; vec.action_dim()];
    let mut env = vec.env_mut(0);
    let height = |env: &crate::env::PupEnv| {
        let p = env.base_position();
        p[2] - env.map().height_at(p[0], p[1])
    };
    let start_height = height(&env);
    let (mut min_height, mut max_tilt, mut terminations, mut nan_resets, mut knee_endings) =
        (start_height, 0.0f32, 0u64, 0u64, 0u64);
    let clearance = match env_cfg_clearance {
        c if c > 0.0 => c,
        _ => KNEEL_CLEARANCE,
    };
    for _ in 0..steps {
        let info = env.step(&action, &mut obs);
        if info.terminated() {
            terminations += 1;
        }
        if info.nan_reset() {
            nan_resets += 1;
        }
        if let Some(l) = info.knelt {
            knee_endings += 1;
            low[l] += 1;
        }
        min_height = min_height.min(height(&env));
        let poses = env.link_poses();
        for (l, p) in poses.iter().enumerate() {
            let above = p[2] - env.map().height_at(p[0], p[1]);
            if knees.contains(&l) && above < clearance {
                low[l] += 1;
            }
        }
        let q = poses[root];
        // The base's z axis in the world: its z component is cos(tilt).
        let up = 1.0 - 2.0 * (q[3] * q[3] + q[4] * q[4]);
        max_tilt = max_tilt.max(up.clamp(-1.0, 1.0).acos().to_degrees());
        for l in env.link_contacts() {
            touching[l] += 1;
        }
    }
    let end_height = height(&env);
    let max_joint_error = env
        .joint_positions()
        .iter()
        .zip(&model.joints)
        .map(|(q, j)| (j.name.clone(), (q - j.default_pos).abs()))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or_default();
    let contacts: Vec<LinkContact> = touching
        .iter()
        .enumerate()
        .filter(|(_, &n)| n > 0)
        .map(|(l, &n)| LinkContact {
            link: model.link_name(l).to_string(),
            fraction: n as f32 / steps as f32,
            foot: feet.contains(&l),
        })
        .collect();
    let kneeling: Vec<String> = low
        .iter()
        .enumerate()
        .filter(|(_, &n)| n > 0 && (knee_endings > 0 || 2 * n > steps))
        .map(|(l, _)| model.link_name(l).to_string())
        .collect();
    let verdict = if terminations > knee_endings {
        StandVerdict::Falls
    } else if knee_endings > 0 || !kneeling.is_empty() || end_height < 0.5 * start_height {
        StandVerdict::Kneels
    } else {
        StandVerdict::Stands
    };
    let hint = match verdict {
        StandVerdict::Stands => None,
        _ if nan_resets > 0 => Some(
            "the state went non-finite: lower `physics.dt`, or check the URDF's masses and inertias".into(),
        ),
        _ if physics.joint_model == JointModel::Impulse && physics.pgs_iterations.count() < 16 => Some(format!(
            "the legs fold (largest joint error {:.2} rad at `{}`): try `[physics] joint_model = \"multibody\"` or `pgs_iterations = 16` (now {})",
            max_joint_error.1, max_joint_error.0, physics.pgs_iterations
        )),
        _ => Some(format!(
            "raise `robot.kp` (now {}) or check `robot.default_joint_pos`: the largest joint error is {:.2} rad at `{}`",
            model.config.kp, max_joint_error.1, max_joint_error.0
        )),
    };
    Ok(StandReport {
        seconds: steps as f32 * physics.dt * physics.decimation as f32,
        start_height,
        min_height,
        end_height,
        max_tilt_deg: max_tilt,
        max_joint_error,
        terminations,
        knee_endings,
        nan_resets,
        contacts,
        kneeling,
        verdict,
        hint,
    })
}

/// The changes [`find_fix`] tries, in order: a stiffer solver, the
/// multibody joint model, then stiffer PD gains (each on its own, then the
/// gains with the multibody model).
fn candidate_fixes(cfg: &EnvConfig) -> Vec<(String, EnvConfig)> {
    let mut out = Vec::new();
    let mut push = |what: String, f: &dyn Fn(&mut EnvConfig)| {
        let mut c = cfg.clone();
        f(&mut c);
        if c != *cfg {
            out.push((what, c));
        }
    };
    push(
        "`[physics] pgs_iterations = 16`".into(),
        &|c: &mut EnvConfig| {
            c.physics.pgs_iterations =
                PgsIterations::Count(c.physics.pgs_iterations.count().max(16))
        },
    );
    push(
        "`[physics] joint_model = \"multibody\"`".into(),
        &|c: &mut EnvConfig| c.physics.joint_model = JointModel::Multibody,
    );
    for factor in [1.5f32, 2.0, 3.0] {
        let (kp, kd) = (cfg.robot.kp * factor, cfg.robot.kd * factor);
        push(
            format!("`[robot] kp = {kp}, kd = {kd}`"),
            &|c: &mut EnvConfig| {
                c.robot.kp = kp;
                c.robot.kd = kd;
            },
        );
    }
    out
}

/// When `cfg`'s robot does not stand, tries the usual fixes one at a time
/// (see `candidate_fixes`) and returns the first that makes it stand, as
/// the config change to make and its report.
pub fn find_fix(cfg: &EnvConfig, seconds: f32) -> Result<Option<(String, StandReport)>, SimError> {
    // From the count the env would use, not from "auto".
    let (cfg, _) = crate::solver::resolve(cfg)?;
    for (what, c) in candidate_fixes(&cfg) {
        let r = stand_check(&c, seconds)?;
        if r.verdict == StandVerdict::Stands {
            return Ok(Some((what, r)));
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pup_stands_on_its_feet() {
        let r = stand_check(&EnvConfig::default(), 3.0).unwrap();
        assert_eq!(r.verdict, StandVerdict::Stands, "{r:?}");
        assert!(r.contacts.iter().all(|c| c.foot), "{:?}", r.contacts);
        assert_eq!(r.contacts.len(), 4, "{:?}", r.contacts);
        assert!(r.hint.is_none());
    }

    #[test]
    fn a_soft_pup_is_told_the_gains_that_make_it_stand() {
        let mut cfg = EnvConfig::default();
        cfg.robot.kp = 8.0;
        cfg.robot.kd = 0.2;
        let r = stand_check(&cfg, 5.0).unwrap();
        assert_ne!(r.verdict, StandVerdict::Stands, "{r:?}");
        let (what, fixed) = find_fix(&cfg, 5.0).unwrap().expect("a fix");
        assert_eq!(fixed.verdict, StandVerdict::Stands);
        assert!(what.contains("kp = "), "{what}");
    }

    #[test]
    fn a_pup_without_gain_falls_and_is_told_why() {
        let mut cfg = EnvConfig::default();
        cfg.robot.kp = 0.0;
        cfg.robot.kd = 0.0;
        let r = stand_check(&cfg, 3.0).unwrap();
        assert_ne!(r.verdict, StandVerdict::Stands, "{r:?}");
        assert!(r.min_height < 0.5 * r.start_height, "{r:?}");
        assert!(r.hint.is_some());
    }
}
