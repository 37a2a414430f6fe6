use std::path::Path;

use pedigree_proto::{JointModel, RobotConfig};

use super::*;
use crate::error::SimError;

#[test]
fn pup_has_twelve_joints_and_realistic_mass() {
    let m = RobotModel::load(&RobotConfig::default(), 1.0).unwrap();
    assert_eq!(m.num_joints(), 12);
    assert!((10.0..=15.0).contains(&m.mass), "mass {}", m.mass);
    let names: Vec<_> = m.joints.iter().take(3).map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["fl_hip", "fl_thigh", "fl_calf"]);
    assert!(m
        .joints
        .iter()
        .all(|j| j.effort > 0.0 && j.lower < j.default_pos && j.default_pos < j.upper));
}

#[test]
fn bad_urdf_is_refused_with_file_name() {
    let cfg = RobotConfig::default();
    let e = RobotModel::from_urdf_str(
        "<robot name='x'><link",
        Path::new("bad.urdf"),
        Path::new("."),
        &cfg,
        1.0,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("bad.urdf") && e.contains("does not parse"),
        "{e}"
    );
    let no_joints = "<robot name='x'><link name='a'><collision><geometry><box size='1 1 1'/></geometry></collision></link></robot>";
    let e = RobotModel::from_urdf_str(no_joints, Path::new("flat.urdf"), Path::new("."), &cfg, 1.0)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("flat.urdf") && e.contains("no revolute joints"),
        "{e}"
    );
}

#[test]
fn q0_for_a_missing_joint_names_the_field() {
    let mut cfg = RobotConfig::default();
    cfg.default_joint_pos.insert("tail".into(), 0.0);
    let e = RobotModel::load(&cfg, 1.0).unwrap_err().to_string();
    assert!(e.contains("robot.default_joint_pos.tail"), "{e}");
}

/// A base and two legs; `knee_effort` is the second joint's limit.
fn two_legs(knee_effort: &str) -> String {
    let link = |name: &str| {
        format!("<link name='{name}'><inertial><mass value='1'/><inertia ixx='0.01' iyy='0.01' izz='0.01' ixy='0' ixz='0' iyz='0'/></inertial><collision><geometry><box size='0.1 0.1 0.1'/></geometry></collision></link>")
    };
    let joint = |name: &str, child: &str, effort: &str| {
        format!("<joint name='{name}' type='revolute'><parent link='base'/><child link='{child}'/><axis xyz='0 1 0'/><limit lower='-1' upper='1' effort='{effort}' velocity='10'/></joint>")
    };
    format!(
        "<robot name='two'>{}{}{}{}{}</robot>",
        link("base"),
        link("a"),
        link("b"),
        joint("hip", "a", "5"),
        joint("knee", "b", knee_effort)
    )
}

fn load_two(text: &str, cfg: &RobotConfig) -> Result<RobotModel, SimError> {
    RobotModel::from_urdf_str(text, Path::new("two.urdf"), Path::new("."), cfg, 1.0)
}

#[test]
fn another_robot_inherits_no_pup_stance_and_every_problem_is_named_at_once() {
    let cfg = RobotConfig {
        urdf: Some("two.urdf".into()),
        ..RobotConfig::default()
    };
    let e = load_two(&two_legs("0"), &cfg).err().unwrap().to_string();
    for part in [
        "two.urdf",
        "joint(s) knee have no positive <limit effort>",
        "[robot.effort_limits]",
        "no angle for joint(s) hip, knee",
    ] {
        assert!(e.contains(part), "missing {part:?} in: {e}");
    }
    assert!(!e.contains("fl_calf"), "the pup's joints leak: {e}");
    let mut fixed = cfg.clone();
    fixed.effort_limits.insert("knee".into(), 7.0);
    fixed.default_joint_pos.insert("hip".into(), 0.2);
    fixed.default_joint_pos.insert("knee".into(), 2.0);
    fixed.default_joint_pos.insert("tail".into(), 0.0);
    let e = load_two(&two_legs("0"), &fixed).err().unwrap().to_string();
    assert!(
        e.contains("`robot.default_joint_pos.tail`: no such joint; joints: hip, knee")
            && e.contains(
                "`robot.default_joint_pos.knee`: 2 is outside the joint's limits [-1, 1]"
            ),
        "{e}"
    );
    fixed.default_joint_pos.remove("tail");
    fixed.default_joint_pos.insert("knee".into(), -0.4);
    let m = load_two(&two_legs("0"), &fixed).unwrap();
    let efforts: Vec<f32> = m.joints.iter().map(|j| j.effort).collect();
    assert_eq!(efforts, [5.0, 7.0], "the config supplies the missing limit");
    assert_eq!(m.joints[1].default_pos, -0.4);
}

#[test]
fn feet_and_knees_named_in_the_config_replace_the_guess_and_bad_names_are_errors() {
    let mut cfg = RobotConfig {
        urdf: Some("two.urdf".into()),
        default_joint_pos: [("hip".to_string(), 0.0), ("knee".to_string(), 0.0)].into(),
        ..RobotConfig::default()
    };
    let guessed = load_two(&two_legs("5"), &cfg).unwrap();
    let names = |m: &RobotModel, l: Vec<usize>| -> Vec<String> {
        l.iter().map(|&i| m.link_name(i).to_string()).collect()
    };
    assert_eq!(names(&guessed, guessed.feet()), ["a", "b"]);
    assert!(guessed.kneeling_links().is_empty());
    assert_eq!(guessed.described(), (false, false));
    cfg.feet = vec!["b".into()];
    cfg.knees = vec!["a".into()];
    let given = load_two(&two_legs("5"), &cfg).unwrap();
    assert_eq!(names(&given, given.feet()), ["b"]);
    assert_eq!(names(&given, given.kneeling_links()), ["a"]);
    assert_eq!(given.described(), (true, true));
    cfg.feet = vec!["paw".into(), "base".into()];
    cfg.knees = vec!["b".into(), "paw".into()];
    cfg.feet.push("b".into());
    let e = load_two(&two_legs("5"), &cfg).err().unwrap().to_string();
    for part in [
        "`robot.feet`: `paw` is not a link; the links with collision shapes: base, a, b",
        "`robot.feet`: `base` is the base",
        "`robot.knees`: `paw` is not a link",
        "`b` is in both `robot.feet` and `robot.knees`",
    ] {
        assert!(e.contains(part), "missing {part:?} in: {e}");
    }
}

#[test]
fn a_missing_mesh_is_named_and_a_shape_of_no_size_is_a_warning() {
    let cfg = RobotConfig {
        urdf: Some("two.urdf".into()),
        default_joint_pos: [("hip".to_string(), 0.0), ("knee".to_string(), 0.0)].into(),
        ..RobotConfig::default()
    };
    let text = two_legs("5")
        .replacen(
            "<box size='0.1 0.1 0.1'/>",
            "<mesh filename='meshes/gone.stl'/>",
            2,
        )
        .replace("<link name='b'><inertial>", "<link name='b'><collision><geometry><sphere radius='0'/></geometry></collision><inertial>");
    let e = load_two(&text, &cfg).err().unwrap().to_string();
    assert!(
        e.contains("link `base` <collision> 0: mesh `meshes/gone.stl` not found")
            && e.contains("link `a` <collision> 0: mesh")
            && e.contains("the root (base) link `base` has no collision shape"),
        "{e}"
    );
    let m = load_two(&two_legs("5").replace("<link name='b'><inertial>", "<link name='b'><collision><geometry><sphere radius='0'/></geometry></collision><inertial>"), &cfg).unwrap();
    assert_eq!(
        m.warnings,
        ["link `b` <collision> 0: sphere of radius 0 collides with nothing"]
    );
}

#[test]
fn the_embedded_pup_keeps_its_stance_for_joints_not_named() {
    let mut cfg = RobotConfig::default();
    cfg.default_joint_pos.insert("fl_calf".into(), -1.4);
    let m = RobotModel::load(&cfg, 1.0).unwrap();
    let q0 = |name: &str| {
        m.joints
            .iter()
            .find(|j| j.name == name)
            .unwrap()
            .default_pos
    };
    assert_eq!(q0("fl_calf"), -1.4);
    assert_eq!(q0("fr_calf"), -1.5);
    assert_eq!(q0("rl_thigh"), 1.0);
}

#[test]
fn spawned_stance_reads_back_q0_in_both_models() {
    let m = RobotModel::load(&RobotConfig::default(), 1.0).unwrap();
    for model in [JointModel::Impulse, JointModel::Multibody] {
        let mut world = PhysicsWorld::new();
        let base = Pose::from_translation(Vector::new(0.0, 0.0, 1.0));
        let r = m.spawn(&mut world, model, false, base, 0);
        world.step();
        let mut q = vec![0.0; 12];
        let mut qd = vec![0.0; 12];
        r.read_joints(&world, &mut q, &mut qd);
        for (qi, j) in q.iter().zip(&m.joints) {
            assert!(
                (qi - j.default_pos).abs() < 0.02,
                "{model:?} {}: {qi} vs {}",
                j.name,
                j.default_pos
            );
        }
    }
}
