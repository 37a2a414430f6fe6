//! Pups that share a world (`physics.pups_per_world`), the explicit PD
//! law (`robot.pd_law = "explicit"`) and motors on joints of their own
//! (`physics.motors_apart`): the torque law by hand, limits, collision
//! groups, what packing changes and does not, resume, and the errors for a
//! packing or a layout that does not fit.

mod common;

use common::{config, noise, replay_from_snapshot, Rollout};
use pedigree_proto::{EnvConfig, JointModel, PdLaw, PgsIterations, RobotConfig};
use pedigree_sim::robot::RobotModel;
use rapier3d::prelude::*;

/// `envs` envs on flat and rough ground, `per_world` to a world, with the
/// explicit PD law.
fn packed(envs: usize, per_world: u32) -> EnvConfig {
    let mut cfg = config(&["flat:0", "rough:0.5"], envs);
    cfg.robot.pd_law = PdLaw::Explicit;
    cfg.physics.pups_per_world = per_world;
    cfg
}

/// Observations of `steps` steps of seeded noise actions.
fn rollout(cfg: EnvConfig, steps: usize) -> Vec<Vec<f32>> {
    let mut r = Rollout::new(cfg);
    let mut state = 11u64;
    let mut actions = vec![0.0; r.env.num_envs() * r.env.action_dim()];
    (0..steps)
        .map(|_| {
            noise(&mut state, &mut actions);
            r.step(&actions);
            r.out.obs.clone()
        })
        .collect()
}

#[test]
fn the_explicit_law_applies_the_hand_computed_torque_within_the_effort() {
    let cfg = RobotConfig {
        pd_law: PdLaw::Explicit,
        ..RobotConfig::default()
    };
    let model = RobotModel::load(&cfg, 1.0).unwrap();
    let mut world = PhysicsWorld::new();
    let robot = model.spawn(
        &mut world,
        JointModel::Impulse,
        false,
        Pose::from_translation(Vector::new(0.0, 0.0, 1.0)),
        0,
    );
    // No motor on any joint: that is what lets rapier batch them.
    for (_, j) in world.impulse_joints.iter() {
        assert!(j.data.motor_axes.is_empty(), "{:?}", j.data.motor_axes);
    }
    let n = model.num_joints();
    let (mut q, mut qd) = (vec![0.0; n], vec![0.0; n]);
    robot.read_joints(&world, &mut q, &mut qd);
    let index = |name: &str| model.joints.iter().position(|j| j.name == name).unwrap();
    let (calf, thigh, hip) = (index("fl_calf"), index("fr_thigh"), index("rl_hip"));
    // One joint a little off its target, one far off (clipped to its
    // effort), one moving; the rest at rest on target.
    let mut targets = q.clone();
    targets[calf] += 0.1;
    targets[thigh] -= 3.0;
    qd[hip] = 2.0;
    let effort: Vec<f32> = model.joints.iter().map(|j| j.effort).collect();
    let mut torques = vec![0.0; n];
    let (kp, kd) = (cfg.kp, cfg.kd);
    robot.apply_pd_torques(
        &mut world,
        &q,
        &qd,
        &targets,
        &effort,
        (kp, kd),
        &mut torques,
    );
    assert!((torques[calf] - kp * 0.1).abs() < 1e-5, "{}", torques[calf]);
    assert_eq!(torques[thigh], -effort[thigh]);
    assert_eq!(torques[hip], -kd * 2.0);
    for (i, t) in torques.iter().enumerate() {
        if ![calf, thigh, hip].contains(&i) {
            assert_eq!(*t, 0.0, "{}", model.joints[i].name);
        }
    }
    // On the bodies: the shin (a leaf: no other actuated joint acts on it)
    // gets the torque about the joint's axis, and the torques on all the
    // bodies sum to zero (each pair equal and opposite).
    let (_, shin) = robot.joint_bodies(calf);
    let on_shin = world.bodies[shin].user_torque();
    assert!(
        (on_shin.length() - torques[calf]).abs() < 1e-5,
        "{on_shin:?}"
    );
    let sum = robot
        .bodies
        .iter()
        .fold(Vector::ZERO, |acc, &b| acc + world.bodies[b].user_torque());
    assert!(sum.length() < 1e-4, "{sum:?}");
}

#[test]
fn pups_sharing_a_world_touch_only_their_own_terrain() {
    let mut r = Rollout::new(packed(4, 4));
    let mut state = 5u64;
    let mut actions = vec![0.0; 4 * 12];
    for _ in 0..60 {
        noise(&mut state, &mut actions);
        r.step(&actions);
    }
    let world = r.env.world_of(0);
    // Every collider's pup, and whether it is that pup's terrain.
    let owner = |c: ColliderHandle| {
        (0..4)
            .find_map(|i| {
                let e = &r.env.envs()[i];
                if e.robot().colliders.contains(&c) {
                    Some((i, false))
                } else if e.terrain_collider() == c {
                    Some((i, true))
                } else {
                    None
                }
            })
            .expect("every collider is a pup's")
    };
    let mut touching = [0; 4];
    for pair in world.contact_pairs().filter(|p| p.has_any_active_contact()) {
        let ((i, terrain1), (j, terrain2)) = (owner(pair.collider1), owner(pair.collider2));
        assert_eq!(i, j, "pups {i} and {j} touch");
        assert_ne!(
            terrain1, terrain2,
            "pup {i} touches itself, or terrains touch"
        );
        touching[i] += 1;
    }
    assert!(
        touching.iter().all(|&n| n > 0),
        "{touching:?}: not every pup stands on its terrain"
    );
}

#[test]
fn packing_keeps_a_pups_statistics_and_a_packed_run_is_deterministic() {
    // Not the bits: rapier orders one world's constraints by its own
    // traversal of every collider, so a packed pup's contacts are swept
    // in another order than when alone, and its unconverged PGS (8 sweeps)
    // lands elsewhere within a few steps (docs/performance.md). What must
    // hold is the distribution: falls and stance under the same random
    // actions, pooled over three seeds, and a packed run is a function of
    // its seeds.
    let stats = |per_world: u32| {
        let (mut ended, mut height) = (0u32, 0.0f64);
        for seed in 0..3 {
            let mut cfg = packed(16, per_world);
            cfg.terrains.truncate(1);
            cfg.seed = seed;
            let mut r = Rollout::new(cfg);
            let mut state = 11 + seed;
            let mut actions = vec![0.0; 16 * 12];
            for _ in 0..300 {
                noise(&mut state, &mut actions);
                ended += r.step(&actions).episodes_ended;
                height += r
                    .env
                    .envs()
                    .iter()
                    .map(|e| f64::from(e.base_position()[2]))
                    .sum::<f64>();
            }
        }
        (f64::from(ended), height / (3.0 * 16.0 * 300.0))
    };
    let ((ended_alone, height_alone), (ended_packed, height_packed)) = (stats(1), stats(16));
    assert!(
        (ended_packed - ended_alone).abs() <= 0.1 * ended_alone,
        "episodes ended: {ended_packed} packed, {ended_alone} alone"
    );
    assert!(
        (height_packed - height_alone).abs() <= 0.005,
        "mean base height: {height_packed} m packed, {height_alone} m alone"
    );
    let once = rollout(packed(8, 8), 30);
    let again = rollout(packed(8, 8), 30);
    assert_eq!(first_difference(&once, &again, 8), None);
}

/// The first (step, env, largest difference) where two rollouts of `envs`
/// envs differ.
fn first_difference(a: &[Vec<f32>], b: &[Vec<f32>], envs: usize) -> Option<(usize, usize, f32)> {
    a.iter().zip(b).enumerate().find_map(|(step, (x, y))| {
        let d = x.len() / envs;
        (0..envs).find_map(|e| {
            let rows = e * d..(e + 1) * d;
            let worst = x[rows.clone()]
                .iter()
                .zip(&y[rows])
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max);
            (worst > 0.0).then_some((step, e, worst))
        })
    })
}

#[test]
fn a_packed_run_restarts_from_a_snapshot_exactly() {
    let (a, b, _) = replay_from_snapshot(packed(4, 4));
    assert_eq!(a.out.obs, b.out.obs);
    assert_eq!(a.env.snapshot(), b.env.snapshot());
}

#[test]
fn a_packing_that_does_not_fit_is_refused_with_its_field() {
    for (per_world, envs, says) in [
        (0, 4, "physics.pups_per_world"),
        (17, 17, "physics.pups_per_world"),
        (3, 4, "does not divide num_envs = 4"),
    ] {
        let mut cfg = packed(envs, per_world);
        cfg.terrains.truncate(1);
        let e = cfg.validate().unwrap_err();
        let e = format!("{}: {}", e.field, e.message);
        assert!(e.contains(says), "{per_world} of {envs}: {e}");
    }
    let mut multibody = packed(4, 4);
    multibody.physics.joint_model = JointModel::Multibody;
    let e = multibody.validate().unwrap_err();
    let e = format!("{}: {}", e.field, e.message);
    assert!(e.contains("robot.pd_law") && e.contains("impulse"), "{e}");
    // Motors apart need motors (the implicit law) and impulse joints.
    let mut explicit = packed(4, 4);
    explicit.physics.motors_apart = true;
    let mut multibody = apart(4, 4);
    multibody.physics.joint_model = JointModel::Multibody;
    for cfg in [explicit, multibody] {
        let e = cfg.validate().unwrap_err();
        assert_eq!(e.field, "physics.motors_apart", "{}", e.message);
        assert!(e.message.contains("implicit"), "{}", e.message);
    }
    apart(4, 4).validate().unwrap();
}

/// `envs` envs on flat and rough ground, `per_world` to a world, under the
/// implicit law with each motor on a joint of its own.
fn apart(envs: usize, per_world: u32) -> EnvConfig {
    let mut cfg = config(&["flat:0", "rough:0.5"], envs);
    cfg.physics.pups_per_world = per_world;
    cfg.physics.motors_apart = true;
    cfg
}

#[test]
fn motors_apart_leave_the_hinges_without_motors_and_drive_their_own_joints() {
    let mut r = Rollout::new(apart(2, 2));
    let action = [
        0.4, -0.8, 0.2, 0.0, 1.0, -1.0, 0.3, -0.3, 0.6, -0.6, 0.1, 0.9,
    ];
    let actions: Vec<f32> = action.iter().chain(&action).copied().collect();
    r.step(&actions);
    let world = r.env.world_of(0);
    let (mut hinges, mut motors) = (0, 0);
    for (_, j) in world.impulse_joints.iter() {
        if j.data.locked_axes.is_empty() {
            motors += 1;
            assert_eq!(j.data.motor_axes, JointAxesMask::ANG_X);
            assert!(!j.data.contacts_enabled());
        } else {
            hinges += 1;
            // A hinge with no motor is what rapier may batch in SIMD lanes.
            assert!(j.data.motor_axes.is_empty(), "{:?}", j.data.motor_axes);
        }
    }
    // Two pups of 12 actuated joints, each a hinge and a motor joint.
    assert_eq!((hinges, motors), (24, 24));
    // Each pup's motor joint between a hinge's two bodies holds the PD
    // target of that joint: its default angle plus the scaled action,
    // within its limits.
    let robot = r.env.robot();
    let (kp, kd) = (robot.config.kp, robot.config.kd);
    for pup in r.env.envs() {
        for (i, spec) in robot.joints.iter().enumerate() {
            let (b1, b2) = pup.robot().joint_bodies(i);
            let (_, motor) = world
                .impulse_joints
                .joints_between(b1, b2)
                .find(|(_, j)| j.data.locked_axes.is_empty())
                .expect("a motor joint beside every hinge");
            let m = motor.data.motor(JointAxis::AngX).unwrap();
            let target = (spec.default_pos + robot.config.action_scale * action[i])
                .clamp(spec.lower, spec.upper);
            assert!((m.target_pos - target).abs() < 1e-6, "{}", spec.name);
            assert_eq!((m.stiffness, m.damping), (kp, kd), "{}", spec.name);
            assert!(m.max_force <= spec.effort, "{}", spec.name);
        }
    }
}

#[test]
fn motors_apart_drive_the_joints_as_the_motors_on_the_hinges_do() {
    // The same law and the same implicit solve, the motor's row swept in
    // another place. Dropped from 3 m (0.7 s in the air: no contact, and
    // no stance to share out between four feet) and driven through three
    // targets, the joints follow one path once the solver converges (50
    // PGS sweeps). At the default 8 the two orders stop short of it in
    // different places, the motors apart the nearer (docs/performance.md).
    let path = |motors_apart: bool, sweeps: u32| {
        let mut cfg = config(&["flat:0"], 1);
        cfg.robot.spawn_height = 3.0;
        cfg.physics.pgs_iterations = PgsIterations::Count(sweeps);
        cfg.physics.motors_apart = motors_apart;
        let mut r = Rollout::new(cfg);
        let mut path = Vec::new();
        for action in [0.8f32, -0.8, 0.3] {
            for _ in 0..10 {
                r.step(&[action; 12]);
                path.extend_from_slice(r.env.envs()[0].joint_positions());
            }
        }
        path
    };
    let apart_by = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0f32, f32::max)
    };
    let (hinge, apart) = (path(false, 50), path(true, 50));
    let converged = apart_by(&hinge, &apart);
    assert!(
        converged < 0.003,
        "converged, the paths differ by {converged} rad"
    );
    let (hinge_8, apart_8) = (path(false, 8), path(true, 8));
    let (off_hinge, off_apart) = (apart_by(&hinge_8, &hinge), apart_by(&apart_8, &apart));
    assert!(
        off_apart <= off_hinge,
        "at 8 sweeps {off_apart} rad off the converged path apart, {off_hinge} rad on the hinges"
    );
}

#[test]
#[should_panic(expected = "cannot be stepped alone")]
fn one_pup_of_a_shared_world_cannot_be_stepped_alone() {
    let mut r = Rollout::new(packed(2, 2));
    let mut obs = vec![0.0; r.env.obs_dim()];
    r.env.env_mut(0).step(&[0.0; 12], &mut obs);
}
