//! Stock quadrupeds nobody here designed, as shipped (pybullet 3.2.7's A1,
//! Mini Cheetah and Laikago, fetched by `launch/setup`): they load
//! unmodified with the configs in `configs/robots/`, the solver's
//! `"auto"` picks what makes each stand, and when one does not, `robot
//! check` finds the change that makes it.

use std::path::PathBuf;

use pedigree_proto::{EnvConfig, JointModel, MeshCollision, PgsIterations};
use pedigree_sim::solver;
use pedigree_sim::stand::find_fix;
use pedigree_sim::{stand_check, RobotModel, StandVerdict};
use rapier3d::prelude::*;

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
fn auto_solver_keeps_8_for_the_a1_and_picks_16_for_the_heavier_bodied_two() {
    // A cache of its own: the choice is not read from an earlier run's.
    let cache = tempfile::tempdir().unwrap();
    for (robot, want) in [("a1", 8), ("mini_cheetah", 16), ("laikago", 16)] {
        let cfg = config(robot);
        assert_eq!(cfg.physics.pgs_iterations, PgsIterations::Auto, "{robot}");
        let (built, choice) = solver::resolve_with_cache(&cfg, Some(cache.path())).unwrap();
        let choice = choice.expect("a URDF's auto is checked");
        assert_eq!(
            built.physics.pgs_iterations,
            PgsIterations::Count(want),
            "{robot}: {choice:?}"
        );
        assert!(
            choice.why.contains(&format!("at {want} it stands")),
            "{robot}: {choice:?}"
        );
        if want > 8 {
            assert!(choice.why.contains("at 8 it "), "{robot}: {choice:?}");
        }
        let r = stand_check(&built, 20.0).unwrap();
        assert_eq!(r.verdict, StandVerdict::Stands, "{robot}: {r:?}");
    }
}

#[test]
fn the_laikago_loads_with_its_toe_spheres_as_feet() {
    // Its toes' visuals are spheres of radius 0 (the viewer's concern); their
    // collisions are 3 cm spheres, and they are the feet.
    let cfg = config("laikago");
    let m = RobotModel::load(&cfg.robot, 1.0).unwrap();
    assert!(m.warnings.is_empty(), "{:?}", m.warnings);
    assert_eq!(feet(&cfg), ["toeRL", "toeRR", "toeFL", "toeFR"]);
}

#[test]
fn the_mini_cheetah_with_mesh_collisions_kneels_at_8_solver_iterations_and_is_told_why() {
    let cfg = config("mini_cheetah");
    assert_eq!(feet(&cfg), ["toe_fr", "toe_fl", "toe_hr", "toe_hl"]);
    // At 8 iterations (the pup's) its legs fold, and the check says what helps.
    let mut soft = cfg.clone();
    soft.physics.pgs_iterations = PgsIterations::Count(8);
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

#[test]
fn the_mini_cheetah_as_convex_decompositions_decomposes_each_mesh_file_once() {
    let mut cfg = config("mini_cheetah");
    cfg.robot.mesh_collision = MeshCollision::ConvexDecomposition;
    let model = RobotModel::load(&cfg.robot, 1.0).unwrap();
    let mut world = PhysicsWorld::new();
    let robot = model.spawn(&mut world, JointModel::Impulse, false, Pose::IDENTITY, 0);
    let (shapes, toes): (Vec<&SharedShape>, Vec<&SharedShape>) = robot
        .colliders
        .iter()
        .map(|&c| world.colliders[c].shared_shape())
        .partition(|s| s.as_ball().is_none());
    // The body, and an abduction link, a thigh and a shin per leg: 13
    // meshes of 4 files, each file decomposed into convex parts once; the
    // toes are spheres in the URDF.
    assert_eq!((shapes.len(), toes.len()), (13, 4));
    for s in &shapes {
        let parts = s.as_compound().expect("a decomposition is a compound");
        assert!(!parts.shapes().is_empty());
    }
    let mut distinct: Vec<&SharedShape> = Vec::new();
    for s in &shapes {
        if !distinct.iter().any(|d| std::sync::Arc::ptr_eq(&d.0, &s.0)) {
            distinct.push(s);
        }
    }
    assert_eq!(distinct.len(), 4, "one decomposition per mesh file");
}
