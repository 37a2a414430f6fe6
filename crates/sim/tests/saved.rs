//! The envs' whole state (`VecEnv::save_state` / `load_state`): restored
//! into fresh envs of the same config, they go on bit for bit as the saved
//! ones, mid-episode, packed or alone, on terrain levels; a state of
//! another format, layout, robot or config is refused with its reason and
//! leaves the envs as they were.

mod common;

use common::{config, noise, Rollout};
use pedigree_proto::EnvConfig;
use pedigree_sim::saved::SIM_STATE_FORMAT;
use pedigree_sim::{SimError, VecEnv};

/// Everything a step hands the learner, as bits, for `steps` steps of
/// seeded noise from `state`.
fn trace(r: &mut Rollout, state: &mut u64, steps: usize) -> Vec<Vec<u32>> {
    let mut actions = vec![0.0; r.env.num_envs() * r.env.action_dim()];
    (0..steps)
        .map(|_| {
            noise(state, &mut actions);
            r.step(&actions);
            let o = &r.out;
            o.obs
                .iter()
                .chain(&o.reward)
                .map(|x| x.to_bits())
                .chain(o.terminated.iter().chain(&o.truncated).map(|&b| b as u32))
                .chain(o.terrain_id.iter().copied())
                .collect()
        })
        .collect()
}

/// Steps `cfg`'s envs `before` steps, saves them, steps `after` more; a
/// fresh `VecEnv` loaded with the save then steps the same `after` steps.
/// Asserts both traces are the same bits; returns the saved bytes.
fn goes_on_exactly(cfg: EnvConfig, before: usize, after: usize) -> Vec<u8> {
    let mut a = Rollout::new(cfg.clone());
    let mut state = 9u64;
    trace(&mut a, &mut state, before);
    let saved = a.env.save_state();
    let mut obs_at_save = vec![0.0; a.out.obs.len()];
    a.env.observe(&mut obs_at_save).unwrap();
    let resume = state;
    let tail_a = trace(&mut a, &mut state, after);

    let mut b = Rollout::new(cfg);
    b.env.load_state(&saved).unwrap();
    let mut obs_b = vec![0.0; b.out.obs.len()];
    b.env.observe(&mut obs_b).unwrap();
    assert_eq!(obs_at_save, obs_b, "the observation at the save");
    let mut state = resume;
    let tail_b = trace(&mut b, &mut state, after);
    for (t, (x, y)) in tail_a.iter().zip(&tail_b).enumerate() {
        assert!(x == y, "step {t} after the load differs");
    }
    assert_eq!(a.env.snapshot(), b.env.snapshot(), "counters and curricula");
    saved
}

#[test]
fn loaded_envs_go_on_as_the_saved_ones_mid_episode() {
    // 40 steps in: every episode is under way (and some have ended), none
    // restarted by the save.
    let saved = goes_on_exactly(
        config(&["flat:0", "rough:0.5", "stairs_up:0.5"], 6),
        40,
        120,
    );
    eprintln!("6 envs alone: {} bytes", saved.len());
}

#[test]
fn packed_worlds_go_on_exactly_too() {
    let mut cfg = config(&["flat:0", "rough:0.5"], 8);
    cfg.physics.pups_per_world = 4;
    let saved = goes_on_exactly(cfg, 40, 120);
    eprintln!("8 envs, 4 a world: {} bytes", saved.len());
}

/// Four envs, two a world, that start on terrain levels up to 3, and
/// short episodes that fetch nothing, which move them down during a run:
/// a save then holds pups that were made again on another map (new
/// handles), and the steps after it move more.
fn moving_levels() -> EnvConfig {
    let mut cfg = config(&["stairs_up:0.6"], 4);
    cfg.task.terrain_levels.levels = 4;
    cfg.task.terrain_levels.max_init_level = 3;
    cfg.task.episode_s = 0.5;
    cfg.physics.pups_per_world = 2;
    cfg
}

#[test]
fn envs_on_terrain_levels_go_on_exactly_across_level_moves() {
    let cfg = moving_levels();
    let levels = |env: &VecEnv| env.snapshot().iter().map(|s| s.level).collect::<Vec<_>>();
    let start = levels(&VecEnv::new(cfg.clone()).unwrap());
    let saved = goes_on_exactly(cfg.clone(), 110, 150);
    let mut at_save = VecEnv::new(cfg).unwrap();
    at_save.load_state(&saved).unwrap();
    assert_ne!(
        levels(&at_save),
        start,
        "some env moved level before the save"
    );
}

#[test]
fn motors_apart_go_on_exactly_across_level_moves() {
    // The motor joints' handles are not in the saved handles: a load finds
    // them in the world again, pups made again on another level included.
    let mut cfg = moving_levels();
    cfg.physics.motors_apart = true;
    goes_on_exactly(cfg, 110, 150);
}

fn refusal(saved: &[u8], cfg: EnvConfig) -> String {
    let mut env = VecEnv::new(cfg).unwrap();
    let before = env.save_state();
    let err = env.load_state(saved).unwrap_err();
    assert!(matches!(err, SimError::SavedState(_)), "{err}");
    assert_eq!(
        env.save_state(),
        before,
        "a refusal leaves the envs as they were"
    );
    err.to_string()
}

#[test]
fn a_state_of_another_layout_robot_config_or_format_is_refused_with_its_reason() {
    let cfg = config(&["flat:0", "rough:0.5"], 4);
    let mut r = Rollout::new(cfg.clone());
    let mut state = 3u64;
    trace(&mut r, &mut state, 5);
    let saved = r.env.save_state();
    let header = VecEnv::saved_header_of(&saved).unwrap();
    assert_eq!(header.format, SIM_STATE_FORMAT);

    let fewer = config(&["flat:0", "rough:0.5"], 2);
    let why = refusal(&saved, fewer);
    assert!(why.contains("4 envs in worlds of 1, these are 2"), "{why}");

    let mut packed = cfg.clone();
    packed.physics.pups_per_world = 2;
    let why = refusal(&saved, packed);
    assert!(
        why.contains("worlds of 1, these are 4 in worlds of 2"),
        "{why}"
    );

    let mut other_layout = cfg.clone();
    other_layout.obs.scan_nx -= 2;
    let why = refusal(&saved, other_layout);
    assert!(why.contains("observation layout"), "{why}");

    // The same joints (so the same layout) in another URDF text.
    let dir = tempfile::tempdir().unwrap();
    let urdf = dir.path().join("other.urdf");
    std::fs::write(
        &urdf,
        format!("{}<!-- another -->\n", pedigree_sim::robot::PUP_URDF),
    )
    .unwrap();
    let mut other_robot = cfg.clone();
    other_robot.robot.urdf = Some(urdf);
    other_robot.robot.default_joint_pos = pedigree_proto::RobotConfig::pup_stance();
    let why = refusal(&saved, other_robot);
    assert!(why.contains("another robot"), "{why}");

    let mut other_task = cfg.clone();
    other_task.task.episode_s += 1.0;
    let why = refusal(&saved, other_task);
    assert!(why.contains("`task` differs"), "{why}");

    let mut other_terrains = cfg.clone();
    other_terrains.terrains.reverse();
    let why = refusal(&saved, other_terrains);
    assert!(why.contains("`terrains` differs"), "{why}");

    // The format is the header's second field, right after the magic
    // string (bincode: a length byte and the text, then a varint).
    let mut newer = saved.clone();
    let at = 1 + "pedigree-sim-state".len();
    newer[at] += 1;
    let why = refusal(&newer, cfg.clone());
    assert!(
        why.contains(&format!("format {}", SIM_STATE_FORMAT + 1)),
        "{why}"
    );

    let why = refusal(b"not a state at all", cfg.clone());
    assert!(why.contains("not a pedigree sim state"), "{why}");
    let why = refusal(&saved[..saved.len() / 2], cfg);
    assert!(why.contains("does not decode"), "{why}");
}
