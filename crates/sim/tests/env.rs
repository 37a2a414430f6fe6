//! The pup's task: standing, curriculum, determinism, layout, NaN safety.

mod common;

use common::{config, noise, replay_from_snapshot, Rollout};
use pedigree_proto::{JointModel, PdLaw, RobotConfig};

#[test]
fn pup_stands_still_under_zero_action_with_both_joint_models() {
    for model in [JointModel::Impulse, JointModel::Multibody] {
        let mut cfg = config(&["flat:0"], 2);
        cfg.physics.joint_model = model;
        let mut r = Rollout::new(cfg);
        let zeros = vec![0.0; 2 * 12];
        for step in 0..150 {
            r.step(&zeros);
            assert_eq!(r.out.terminated, [0, 0], "{model:?}: fell at step {step}");
        }
        let z = r.env.envs()[0].base_position()[2];
        assert!((0.22..0.36).contains(&z), "{model:?}: base height {z}");
    }
}

#[test]
fn every_terrain_type_at_difficulty_one_stays_finite_under_random_actions() {
    let kinds = [
        "flat:1",
        "slope_up:1",
        "slope_down:1",
        "stairs_up:1",
        "stairs_down:1",
        "rough:1:3",
        "obstacles:1:4",
        "stepping_stones:1",
    ];
    let mut r = Rollout::new(config(&kinds, kinds.len()));
    let mut rng = 0x1234_5678_u64;
    let mut actions = vec![0.0; kinds.len() * 12];
    let mut nan_resets = 0;
    for _ in 0..400 {
        noise(&mut rng, &mut actions);
        nan_resets += r.step(&actions).nan_resets;
        assert!(
            r.out.obs.iter().all(|v| v.is_finite()),
            "non-finite observation escaped"
        );
        assert!(
            r.out.reward.iter().all(|v| v.is_finite()),
            "non-finite reward escaped"
        );
    }
    assert_eq!(nan_resets, 0, "physics went non-finite");
    for (i, e) in r.env.envs().iter().enumerate() {
        let drift = e.robot().max_anchor_drift(r.env.world_of(i));
        assert!(
            drift < 0.05,
            "{}: joint anchors {drift} m apart",
            e.genome()
        );
    }
}

#[test]
fn fetched_treat_moves_next_spawn_farther() {
    let cfg = config(&["flat:0"], 1);
    let (d0, delta) = (cfg.task.curriculum.d_init, cfg.task.curriculum.delta);
    let mut r = Rollout::new(cfg);
    let treat = r.env.envs()[0].treat();
    r.env.env_mut(0).place_base(treat[0], treat[1]);
    r.step(&[0.0; 12]);
    let e = &r.env.envs()[0];
    assert_eq!(e.stats().fetches, 1);
    assert!((e.curriculum().distance() - (d0 + delta)).abs() < 1e-6);
    // The next treat spawned d0 + Δ from where the base was at the fetch.
    let treat_dist = r.out.obs[e.layout().field("treat_dist").unwrap().offset] / 0.2;
    assert!(
        (treat_dist - (d0 + delta)).abs() < 0.05,
        "next treat at {treat_dist}"
    );
    assert!(
        r.out.reward[0] > 5.0,
        "fetch bonus paid: {}",
        r.out.reward[0]
    );
}

#[test]
fn missed_episode_pulls_treat_closer() {
    let mut cfg = config(&["flat:0"], 1);
    cfg.task.episode_s = 0.2; // 10 policy steps
    cfg.task.curriculum.d_init = 2.0;
    let mut r = Rollout::new(cfg);
    for _ in 0..10 {
        r.step(&[0.0; 12]);
    }
    assert_eq!(r.out.truncated, [1], "time limit is a truncation");
    assert_eq!(r.out.terminated, [0], "time limit is not a termination");
    assert!((r.env.envs()[0].curriculum().distance() - 1.5).abs() < 1e-6);
}

#[test]
fn missed_episodes_never_pull_the_treat_below_d_min() {
    let mut cfg = config(&["flat:0"], 1);
    cfg.task.episode_s = 0.1;
    cfg.task.curriculum.d_init = 1.0;
    cfg.task.curriculum.d_min = 0.75;
    let mut r = Rollout::new(cfg);
    for _ in 0..30 {
        r.step(&[0.0; 12]);
    }
    assert!(r.env.envs()[0].stats().episodes >= 5);
    assert_eq!(r.env.envs()[0].curriculum().distance(), 0.75);
}

#[test]
fn same_seed_gives_bit_identical_rollouts_and_another_seed_does_not() {
    let run = |seed: u64| {
        let mut cfg = config(&["rough:0.8:2", "stairs_up:0.5"], 4);
        cfg.seed = seed;
        let mut r = Rollout::new(cfg);
        let mut rng = 99u64;
        let mut actions = vec![0.0; 4 * 12];
        let mut trace = Vec::new();
        for _ in 0..60 {
            noise(&mut rng, &mut actions);
            r.step(&actions);
            trace.extend(r.out.obs.iter().map(|v| v.to_bits()));
            trace.extend(r.out.reward.iter().map(|v| v.to_bits()));
        }
        trace
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

#[test]
fn observation_follows_the_documented_layout() {
    let mut r = Rollout::new(config(&["flat:0"], 1));
    for _ in 0..25 {
        r.step(&[0.0; 12]);
    }
    let e = &r.env.envs()[0];
    let layout = *e.layout();
    assert_eq!(r.out.obs.len(), layout.obs_dim());
    let f = |name: &str| {
        let f = layout.field(name).unwrap();
        r.out.obs[f.offset..f.offset + f.len].to_vec()
    };
    let g = f("projected_gravity");
    assert!(
        g[2] < -0.98 && g[0].abs() < 0.1 && g[1].abs() < 0.1,
        "upright: {g:?}"
    );
    assert!(
        f("joint_pos").iter().all(|q| q.abs() < 0.3),
        "near q0: {:?}",
        f("joint_pos")
    );
    assert!(f("last_action").iter().all(|&a| a == 0.0));
    let base = e.base_position();
    let treat = e.treat();
    let dist = ((treat[0] - base[0]).powi(2) + (treat[1] - base[1]).powi(2)).sqrt();
    assert!((f("treat_dist")[0] - 0.2 * dist).abs() < 1e-4);
    let tp = f("treat_pos");
    assert!(((tp[0].powi(2) + tp[1].powi(2)).sqrt() - 0.2 * dist).abs() < 1e-4);
    let expected_scan = ((base[2] - 0.3).clamp(-1.0, 1.0)) * 5.0;
    assert!(f("height_scan")
        .iter()
        .all(|h| (h - expected_scan).abs() < 1e-4));
    assert_eq!(
        layout.hash(),
        config(&["rough:1"], 3)
            .obs_layout(
                &pedigree_sim::RobotModel::load(&RobotConfig::default(), 1.0)
                    .unwrap()
                    .joint_names()
            )
            .hash(),
        "terrain does not change the layout"
    );
}

#[test]
fn forced_non_finite_state_is_reset_flagged_and_counted() {
    let mut r = Rollout::new(config(&["flat:0"], 2));
    r.env.env_mut(0).set_base_velocity([f32::NAN, 0.0, 0.0]);
    let s = r.step(&[0.0; 24]);
    assert_eq!(s.nan_resets, 1);
    assert_eq!(r.out.terminated[0], 1, "the episode ends");
    assert_eq!(r.out.terminated[1], 0, "the other env is untouched");
    assert!(r.out.obs.iter().all(|v| v.is_finite()));
    assert!(r.out.reward.iter().all(|v| v.is_finite()));
    assert_eq!(r.env.envs()[0].stats().nan_resets, 1);
    // It goes on stepping normally afterwards.
    let s = r.step(&[0.0; 24]);
    assert_eq!(s.nan_resets, 0);
    // A non-finite action is not fed to physics either.
    let mut actions = vec![0.0; 24];
    actions[3] = f32::INFINITY;
    assert_eq!(r.step(&actions).nan_resets, 0);
}

#[test]
fn bad_config_and_bad_urdf_are_clear_errors() {
    let mut cfg = config(&["flat:0"], 1);
    cfg.physics.decimation = 0;
    let e = pedigree_sim::VecEnv::new(cfg).err().unwrap().to_string();
    assert!(e.contains("physics.decimation"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let urdf = dir.path().join("broken.urdf");
    std::fs::write(&urdf, "<robot name='b'><link name='x'>").unwrap();
    let mut cfg = config(&["flat:0"], 1);
    cfg.robot.urdf = Some(urdf.clone());
    let e = pedigree_sim::VecEnv::new(cfg).err().unwrap().to_string();
    assert!(
        e.contains("broken.urdf") && e.contains("does not parse"),
        "{e}"
    );
    let mut cfg = config(&["flat:0"], 1);
    cfg.robot.urdf = Some(dir.path().join("missing.urdf"));
    let e = pedigree_sim::VecEnv::new(cfg).err().unwrap().to_string();
    assert!(
        e.contains("missing.urdf") && e.contains("cannot read"),
        "{e}"
    );
}

#[test]
fn buffers_of_the_wrong_size_are_refused() {
    let mut r = Rollout::new(config(&["flat:0"], 2));
    let e = r
        .env
        .step(&[0.0; 12], r.out.buffers())
        .unwrap_err()
        .to_string();
    assert!(e.contains("actions") && e.contains("24"), "{e}");
}

#[test]
fn terrain_scores_report_distance_and_fetches_per_terrain() {
    let mut r = Rollout::new(config(&["flat:0", "rough:0.5"], 4));
    let treat = r.env.envs()[0].treat();
    r.env.env_mut(0).place_base(treat[0], treat[1]);
    r.step(&[0.0; 48]);
    let scores = r.env.terrain_scores();
    assert_eq!(scores.len(), 2);
    assert_eq!(scores[0].envs, 2);
    assert_eq!(scores[0].median_distance, 1.25, "median of 1.5 and 1.0");
    assert_eq!(scores[1].median_distance, 1.0);
    assert_eq!(r.out.terrain_id, [0, 1, 0, 1]);
}

#[test]
fn fetch_works_with_multibody_joints_too() {
    let mut cfg = config(&["flat:0"], 1);
    cfg.physics.joint_model = JointModel::Multibody;
    let d0 = cfg.task.curriculum.d_init;
    let mut r = Rollout::new(cfg);
    let treat = r.env.envs()[0].treat();
    r.env.env_mut(0).place_base(treat[0], treat[1]);
    let base = r.env.envs()[0].base_position();
    assert!((base[0] - treat[0]).abs() < 1e-3 && (base[1] - treat[1]).abs() < 1e-3);
    r.step(&[0.0; 12]);
    assert_eq!(r.env.envs()[0].stats().fetches, 1);
    assert!(r.env.envs()[0].curriculum().distance() > d0);
}

#[test]
fn stepping_on_several_threads_gives_the_same_rollout() {
    // Each thread steps its own run of worlds and then takes worlds from
    // the back of the others', so which thread steps a world changes with
    // the load; five worlds of one pup (runs of 2, 2, 1), and four of two
    // (runs of 2, 2 and none: the third thread only takes), on three
    // threads.
    for (envs, per_world) in [(5, 1), (8, 2)] {
        let mut cfg = config(&["rough:0.5", "flat:0"], envs);
        cfg.physics.pups_per_world = per_world;
        let mut one = Rollout::new(cfg.clone());
        let mut three = Rollout::new(cfg);
        three.env.set_threads(3);
        let mut state = 9u64;
        let mut actions = vec![0.0; envs * one.env.action_dim()];
        for _ in 0..40 {
            noise(&mut state, &mut actions);
            assert_eq!(one.step(&actions), three.step(&actions));
            assert_eq!(one.out.obs, three.out.obs);
            assert_eq!(one.out.reward, three.out.reward);
            assert_eq!(one.out.terminated, three.out.terminated);
            assert_eq!(one.out.truncated, three.out.truncated);
            assert_eq!(one.out.terrain_id, three.out.terrain_id);
        }
        assert_eq!(one.env.snapshot(), three.env.snapshot());
    }
}

#[test]
fn final_observations_are_written_for_ended_episodes_only_and_change_nothing_else() {
    let mut cfg = config(&["rough:0.5", "flat:0"], 4);
    cfg.task.episode_s = 0.5;
    let mut plain = Rollout::new(cfg.clone());
    let mut keeping = Rollout::new(cfg);
    let (b, d) = (4, keeping.env.obs_dim());
    let mut state = 3u64;
    let mut actions = vec![0.0; b * keeping.env.action_dim()];
    let sentinel = -123.0;
    let mut ended = 0;
    for _ in 0..60 {
        noise(&mut state, &mut actions);
        plain.step(&actions);
        let mut final_obs = vec![sentinel; b * d];
        let mut out = keeping.out.buffers();
        out.final_obs = Some(&mut final_obs);
        keeping.env.step(&actions, out).unwrap();
        assert_eq!(
            plain.out.obs, keeping.out.obs,
            "keeping finals changes the rollout"
        );
        for i in 0..b {
            let row = &final_obs[i * d..(i + 1) * d];
            if keeping.out.terminated[i] == 1 || keeping.out.truncated[i] == 1 {
                ended += 1;
                assert!(row.iter().all(|x| x.is_finite() && *x != sentinel));
                assert_ne!(row, &keeping.out.obs[i * d..(i + 1) * d]);
            } else {
                assert!(
                    row.iter().all(|&x| x == sentinel),
                    "env {i}'s row was written"
                );
            }
        }
    }
    assert!(ended > 0, "no episode of 0.5 s ended in 60 steps");
    let mut short = vec![0.0; d];
    let mut out = keeping.out.buffers();
    out.final_obs = Some(&mut short);
    assert!(
        keeping.env.step(&actions, out).is_err(),
        "a short final_obs is refused"
    );
}

#[test]
fn reseeding_gives_the_envs_a_fresh_build_gives() {
    let cfg = config(&["rough:0.5"], 3);
    let mut a = Rollout::new(cfg.clone());
    let mut state = 5u64;
    let mut actions = vec![0.0; 3 * a.env.action_dim()];
    for _ in 0..20 {
        noise(&mut state, &mut actions);
        a.step(&actions);
    }
    a.env.reseed(42).unwrap();
    let mut fresh_cfg = cfg;
    fresh_cfg.seed = 42;
    let b = Rollout::new(fresh_cfg);
    let mut obs = vec![0.0; b.out.obs.len()];
    a.env.observe(&mut obs).unwrap();
    assert_eq!(obs, b.out.obs);
    assert_eq!(a.env.snapshot(), b.env.snapshot());
}

#[test]
fn restart_from_a_snapshot_reproduces_the_run() {
    let (a, mut b, snap) = replay_from_snapshot(config(&["flat:0"], 2));
    assert_eq!(a.out.obs, b.out.obs);
    assert!(
        b.env.restore(&snap[..1]).is_err(),
        "a snapshot of another size is refused"
    );
}

#[test]
fn penalised_links_on_the_ground_cost_link_contact_per_second_each() {
    // The pup's calves are its feet and rest on the ground standing: named
    // as penalised, the four of them cost 4 × weight × dt per step.
    let mut cfg = config(&["flat:0"], 1);
    cfg.robot.penalised = ["fl_calf", "fr_calf", "rl_calf", "rr_calf"]
        .map(String::from)
        .to_vec();
    cfg.task.reward.link_contact = 2.0;
    let dt = cfg.policy_dt();
    let mut env = pedigree_sim::VecEnv::new(cfg.clone()).unwrap();
    let zeros = vec![0.0; 12];
    let mut obs = vec![0.0; env.obs_dim()];
    let mut last = 0.0;
    for _ in 0..50 {
        last = env.env_mut(0).step(&zeros, &mut obs).terms.link_contact;
    }
    assert!(
        (last + 4.0 * 2.0 * dt).abs() < 1e-6,
        "standing on four penalised calves: {last}"
    );
    // Unnamed (the default), nothing is charged.
    let mut plain = pedigree_sim::VecEnv::new(config(&["flat:0"], 1)).unwrap();
    for _ in 0..50 {
        let t = plain.env_mut(0).step(&zeros, &mut obs).terms;
        assert_eq!(t.link_contact, 0.0);
    }
}

/// The pup dropped from `spawn_height` m and held at its default pose:
/// the feet-air-time term of every policy step for 1.5 s.
fn air_time_terms_of_a_drop(spawn_height: f32, weight: f32) -> Vec<f32> {
    let mut cfg = config(&["flat:0"], 1);
    cfg.robot.spawn_height = spawn_height;
    cfg.task.reward.feet_air_time = weight;
    let steps = (1.5 / cfg.policy_dt()) as usize;
    let mut env = pedigree_sim::VecEnv::new(cfg).unwrap();
    let zeros = vec![0.0; 12];
    let mut obs = vec![0.0; env.obs_dim()];
    (0..steps)
        .map(|_| {
            let info = env.env_mut(0).step(&zeros, &mut obs);
            let t = info.terms;
            let others = t.fetch
                + t.progress
                + t.alive
                + t.torque
                + t.action_rate
                + t.orientation
                + t.termination
                + t.link_contact;
            assert!(
                (info.reward - others - t.feet_air_time).abs() < 1e-5,
                "the reward holds the term: {info:?}"
            );
            t.feet_air_time
        })
        .collect()
}

#[test]
fn feet_air_time_pays_each_touchdown_its_swing_beyond_half_a_second() {
    let weight = 2.0;
    let dt = config(&["flat:0"], 1).policy_dt();
    // Spawned 6 cm above its standing height (the default), the pup drops
    // onto its feet: a short swing, whose touchdowns cost, each at most the
    // 0.5 s target's worth. Standing after that, nothing is paid.
    let spawn = air_time_terms_of_a_drop(0.34, weight);
    let landing = (0.25 / dt) as usize;
    let paid: Vec<f32> = spawn[..landing]
        .iter()
        .copied()
        .filter(|&t| t != 0.0)
        .collect();
    assert!(
        !paid.is_empty(),
        "no touchdown after the spawn drop: {spawn:?}"
    );
    assert!(
        paid.iter().all(|&t| t < 0.0),
        "a short swing is charged: {paid:?}"
    );
    assert!(
        paid.iter().sum::<f32>() >= -4.0 * weight * dt * 0.5 - 1e-6,
        "four feet, each less than the target short: {paid:?}"
    );
    assert!(
        spawn[landing..].iter().all(|&t| t == 0.0),
        "standing: {spawn:?}"
    );
    // Falling from 2.5 m takes ≈ 0.65 s: the first touchdown is paid.
    let long = air_time_terms_of_a_drop(2.5, weight);
    let first = long.iter().copied().find(|&t| t != 0.0);
    assert!(
        first.is_some_and(|t| t > 0.0 && t <= 4.0 * weight * dt * 0.25),
        "a 0.65 s swing earns (0.65 − 0.5) s: {first:?}"
    );
    // Off (the default), the term is never paid.
    assert!(air_time_terms_of_a_drop(2.5, 0.0).iter().all(|&t| t == 0.0));
}

/// The mean and the largest joint speed (rad/s) of the pup's env 0 over 30
/// policy steps of alternating full actions, with every joint's velocity
/// limit `limit`, under joint model `model`.
fn joint_speeds(model: JointModel, law: PdLaw, limit: Option<f32>) -> (f32, f32) {
    let mut cfg = config(&["flat:0"], 1);
    cfg.physics.joint_model = model;
    cfg.robot.pd_law = law;
    if let Some(v) = limit {
        cfg.robot.enforce_velocity_limits = true;
        for leg in ["fl", "fr", "rl", "rr"] {
            for joint in ["hip", "thigh", "calf"] {
                cfg.robot
                    .velocity_limits
                    .insert(format!("{leg}_{joint}"), v);
            }
        }
    }
    let mut env = pedigree_sim::VecEnv::new(cfg).unwrap();
    let mut obs = vec![0.0; env.obs_dim()];
    let (mut sum, mut max) = (0.0f32, 0.0f32);
    for step in 0..30 {
        let a = if step % 6 < 3 { 4.0 } else { -4.0 };
        let mut e = env.env_mut(0);
        e.step(&[a; 12], &mut obs);
        for v in e.joint_velocities() {
            sum += v.abs();
            max = max.max(v.abs());
        }
    }
    (sum / (30.0 * 12.0), max)
}

#[test]
fn joints_past_their_velocity_limits_are_not_driven_faster() {
    for (model, law) in [
        (JointModel::Impulse, PdLaw::Implicit),
        (JointModel::Multibody, PdLaw::Implicit),
        (JointModel::Impulse, PdLaw::Explicit),
    ] {
        let (free, free_max) = joint_speeds(model, law, None);
        let (limited, limited_max) = joint_speeds(model, law, Some(3.0));
        assert!(
            free > 10.0,
            "{model:?} {law:?}: the swing is too slow to test: {free}"
        );
        assert!(
            free_max > 20.0,
            "{model:?} {law:?}: no joint past 20 rad/s: {free_max}"
        );
        // A hard limit: after every physics step no joint is faster than
        // 3 rad/s (a hair over where slowing one joint nudged its neighbour
        // in the last of the three sweeps).
        assert!(
            limited_max <= 3.0 * 1.01,
            "{model:?} {law:?}: {limited_max} rad/s at a 3 rad/s limit"
        );
        assert!(
            limited < 0.3 * free,
            "{model:?} {law:?}: {limited} rad/s vs {free} unlimited"
        );
    }
    // Not enforced unless asked: the limits alone change nothing.
    let mut cfg = config(&["flat:0"], 1);
    cfg.robot.velocity_limits.insert("fl_calf".into(), 3.0);
    let m = pedigree_sim::RobotModel::load(&cfg.robot, 1.0).unwrap();
    assert_eq!(
        m.joints
            .iter()
            .find(|j| j.name == "fl_calf")
            .unwrap()
            .velocity,
        Some(3.0)
    );
    assert_eq!(
        m.joints[0].velocity,
        Some(20.0),
        "the pup's URDF gives 20 rad/s"
    );
}

/// One env on stairs_up:0.5 under three terrain levels, whose first treat
/// (at `d_init` = `d_min` = 1 m) is far enough to promote, in 10-step
/// episodes.
fn levelled_stairs() -> Rollout {
    levelled_stairs_promoting_at(1.0)
}

/// One env on stairs_up:0.5 under three terrain levels promoting at
/// `promote_distance` and demoting below 1 m, treats from 1 m (`d_init` =
/// `d_min`), in 10-step episodes.
fn levelled_stairs_promoting_at(promote_distance: f32) -> Rollout {
    let mut cfg = config(&["stairs_up:0.5"], 1);
    cfg.task.episode_s = 0.2;
    cfg.task.curriculum.d_min = 1.0;
    cfg.task.terrain_levels.levels = 3;
    cfg.task.terrain_levels.promote_distance = promote_distance;
    cfg.task.terrain_levels.demote_distance = 1.0;
    Rollout::new(cfg)
}

/// Fetches env 0's treat, then idles to the end of its episode.
fn fetch_then_idle(r: &mut Rollout) {
    let treat = r.env.envs()[0].treat();
    r.env.env_mut(0).place_base(treat[0], treat[1]);
    idle_out_the_episode(r);
}

/// Steps env 0 with zero actions until its episode ends.
fn idle_out_the_episode(r: &mut Rollout) {
    let episodes = r.env.envs()[0].stats().episodes;
    while r.env.envs()[0].stats().episodes == episodes {
        r.step(&[0.0; 12]);
    }
}

/// Height of `map` at a point on the stair pyramid's flights.
fn stair_height(map: &pedigree_sim::HeightMap) -> f32 {
    map.height_at(2.0, 0.3)
}

#[test]
fn terrain_levels_move_an_env_up_on_a_far_fetch_and_down_on_an_episode_without_one() {
    let mut r = levelled_stairs();
    let levels = pedigree_proto::TerrainLevelsConfig {
        levels: 3,
        ..Default::default()
    };
    let maps: Vec<_> = levels
        .level_genomes(&"stairs_up:0.5".parse().unwrap())
        .iter()
        .map(|g| pedigree_sim::generate(g, &r.env.config().map))
        .collect();
    assert!(
        stair_height(&maps[1]) != stair_height(&maps[2]),
        "the levels must differ where the test looks"
    );
    let e = &r.env.envs()[0];
    assert_eq!(
        (e.level(), e.level_difficulty()),
        (0, 0.0),
        "envs start easiest"
    );
    assert_eq!(stair_height(e.map()), stair_height(&maps[0]));

    fetch_then_idle(&mut r);
    let e = &r.env.envs()[0];
    assert_eq!((e.level(), e.level_difficulty()), (1, 0.25));
    assert_eq!(
        e.curriculum().distance(),
        1.0,
        "the treat curriculum starts again at d_init on a new level"
    );
    assert_eq!(
        stair_height(e.map()),
        stair_height(&maps[1]),
        "the env is on level 1's map"
    );
    assert_eq!(
        e.genome().difficulty,
        0.5,
        "it is still reported as the terrain configured"
    );
    assert_eq!(r.env.terrain_scores()[0].mean_difficulty, 0.25);

    idle_out_the_episode(&mut r);
    assert_eq!(
        r.env.envs()[0].level(),
        0,
        "an episode without a fetch moves it down"
    );
    idle_out_the_episode(&mut r);
    assert_eq!(r.env.envs()[0].level(), 0, "and level 0 is the floor");

    for want in [1, 2, 2] {
        fetch_then_idle(&mut r);
        assert_eq!(
            r.env.envs()[0].level(),
            want,
            "the top level is the ceiling"
        );
    }
    let e = &r.env.envs()[0];
    assert_eq!(e.level_difficulty(), 0.5);
    assert_eq!(stair_height(e.map()), stair_height(&maps[2]));
    assert_eq!(e.stats().episodes, 6, "counters outlive the moves");
}

#[test]
fn a_fetch_nearer_than_promote_distance_keeps_the_level() {
    let mut r = levelled_stairs_promoting_at(3.0);
    fetch_then_idle(&mut r);
    assert_eq!(r.env.envs()[0].level(), 0, "a 1 m fetch is below 3 m");
    let one_up = pedigree_sim::EnvSnapshot {
        level: 1,
        ..r.env.envs()[0].snapshot()
    };
    r.env.env_mut(0).restore(&one_up);
    fetch_then_idle(&mut r);
    assert_eq!(
        r.env.envs()[0].level(),
        1,
        "a fetch between demote_distance and promote_distance stays"
    );
}

#[test]
fn scores_and_recordings_never_use_terrain_levels() {
    let mut cfg = config(&["stairs_up:0.5"], 1);
    cfg.task.terrain_levels.levels = 4;
    let scoring = pedigree_sim::ladder::scoring_config(&cfg, cfg.terrains[0], 4, 8.0, 1);
    assert!(!scoring.task.terrain_levels.enabled());
    let env = pedigree_sim::VecEnv::new(scoring).unwrap();
    assert!(env.envs().iter().all(|e| e.level_difficulty() == 0.5));
}

#[test]
fn restart_from_a_snapshot_reproduces_a_run_across_terrain_levels() {
    let mut a = levelled_stairs();
    fetch_then_idle(&mut a);
    assert_eq!(a.env.envs()[0].level(), 1);
    let snap = a.env.snapshot();
    assert_eq!(snap[0].level, 1);
    a.env.restart(3);
    // A fresh env at level 0, given the snapshot, moves to level 1's map.
    let mut b = levelled_stairs();
    b.env.restore(&snap).unwrap();
    assert_eq!(b.env.envs()[0].level(), 1);
    b.env.restart(3);
    assert_eq!(b.env.snapshot(), snap);
    let mut state = 11u64;
    let mut actions = vec![0.0; 12];
    for _ in 0..25 {
        noise(&mut state, &mut actions);
        a.step(&actions);
        b.step(&actions);
        assert_eq!(a.out.obs, b.out.obs);
        assert_eq!(a.env.snapshot(), b.env.snapshot());
    }
    // A snapshot written before levels existed reads as level 0.
    let old: pedigree_sim::EnvSnapshot = serde_json::from_str(
        r#"{"distance": 1.5, "stats": {"episodes": 2, "fetches": 1, "nan_resets": 0, "last_episode_fetches": 1}}"#,
    )
    .unwrap();
    assert_eq!(old.level, 0);
}

#[test]
fn max_init_level_starts_envs_spread_over_the_lower_levels_alike_on_every_build() {
    let mut cfg = config(&["stairs_up:0.5"], 24);
    cfg.task.terrain_levels.levels = 10;
    cfg.task.terrain_levels.max_init_level = 3;
    let levels = |cfg: &pedigree_proto::EnvConfig| -> Vec<usize> {
        let env = pedigree_sim::VecEnv::new(cfg.clone()).unwrap();
        env.envs().iter().map(|e| e.level()).collect()
    };
    let spread = levels(&cfg);
    assert!(spread.iter().all(|&l| l <= 3), "{spread:?}");
    assert!(
        spread.iter().any(|&l| l > 0) && spread.contains(&0),
        "{spread:?}"
    );
    assert_eq!(levels(&cfg), spread, "a function of the job's seed");
    let env = pedigree_sim::VecEnv::new(cfg.clone()).unwrap();
    for e in env.envs() {
        let want = 0.5 * e.level() as f32 / 9.0;
        assert!((e.level_difficulty() - want).abs() < 1e-6);
    }
    cfg.task.terrain_levels.max_init_level = 0;
    assert!(levels(&cfg).iter().all(|&l| l == 0));
}
