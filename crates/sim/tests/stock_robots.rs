//! Stock quadrupeds nobody here designed, as shipped (pybullet 3.2.7's A1
//! and Mini Cheetah, fetched by `launch/setup`): they load unmodified with
//! the configs in `configs/robots/`, stand holding their pose, and when
//! they do not, `robot check` finds the change that makes them.

use std::path::PathBuf;

use pedigree_proto::EnvConfig;
use pedigree_sim::stand::find_fix;
use pedigree_sim::{stand_check, RobotModel, StandVerdict};

fn config(robot: &str) -> EnvConfig {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    assert!(
        root.join(".venv/stock-robots/VERSION").exists(),
        "the stock robots are missing: run ./launch/setup (it fetches them into .venv/stock-robots)"
    );
    EnvConfig::from_file(root.join(format!("configs/robots/{robot}.toml"))).unwrap()
}

fn feet(cfg: &EnvConfig) -> Vec<String> {
    let m = RobotModel::load(&cfg.robot, 1.0).unwrap();
    m.feet()
        .iter()
        .map(|&l| m.link_name(l).to_string())
        .collect()
}

#[test]
fn the_a1_as_shipped_stands_on_its_four_toes() {
    let cfg = config("a1");
    assert_eq!(feet(&cfg), ["FR_toe", "FL_toe", "RR_toe", "RL_toe"]);
    let r = stand_check(&cfg, 20.0).unwrap();
    assert_eq!(r.verdict, StandVerdict::Stands, "{r:?}");
    assert!(r.end_height > 0.2 && r.max_tilt_deg < 10.0, "{r:?}");
}

#[test]
fn the_mini_cheetah_with_mesh_collisions_stands_with_16_solver_iterations() {
    let cfg = config("mini_cheetah");
    assert_eq!(feet(&cfg), ["toe_fr", "toe_fl", "toe_hr", "toe_hl"]);
    let r = stand_check(&cfg, 20.0).unwrap();
    assert_eq!(r.verdict, StandVerdict::Stands, "{r:?}");
    // With the default solver its legs fold, and the check says what helps.
    let mut soft = cfg.clone();
    soft.physics.pgs_iterations = 8;
    let r = stand_check(&soft, 20.0).unwrap();
    assert_ne!(r.verdict, StandVerdict::Stands, "{r:?}");
    let (what, fixed) = find_fix(&soft, 20.0).unwrap().expect("a fix");
    assert!(what.contains("pgs_iterations = 16"), "{what}");
    assert_eq!(fixed.verdict, StandVerdict::Stands);
}

#[test]
fn an_a1_at_soft_gains_kneels_its_episodes_end_and_it_is_told_the_gains_that_help() {
    let mut cfg = config("a1");
    cfg.robot.kp = 20.0;
    cfg.robot.kd = 0.5;
    for (joint, q) in cfg.robot.default_joint_pos.iter_mut() {
        // The stance legged_gym gives the A1.
        *q = if joint.contains("hip") {
            0.0
        } else if joint.contains("upper") {
            0.9
        } else {
            -1.8
        };
    }
    let r = stand_check(&cfg, 20.0).unwrap();
    assert_eq!(r.verdict, StandVerdict::Kneels, "{r:?}");
    // Its knees (the `*_lower` frames) come down and end its episodes.
    assert!(
        r.knee_endings > 0 && r.terminations == r.knee_endings,
        "{r:?}"
    );
    assert!(
        !r.kneeling.is_empty() && r.kneeling.iter().all(|l| l.ends_with("_lower")),
        "{:?}",
        r.kneeling
    );
    let (what, _) = find_fix(&cfg, 20.0).unwrap().expect("a fix");
    assert!(what.contains("kp = "), "{what}");
}
