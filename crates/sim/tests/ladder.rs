//! The scoring protocols on real envs: rungs start where they say, the
//! outcomes feed d*, a seed fixes the result, saturate stops when d does.

mod common;

use common::{config, noise};
use pedigree_proto::eval::LadderPlan;
use pedigree_proto::EpisodeEnd;
use pedigree_proto::{Censoring, EnvConfig, TerrainGenome};
use pedigree_sim::ladder::{run_ladder, run_saturate, scoring_config};
use pedigree_sim::score::ladder_score;

fn short_episodes() -> EnvConfig {
    let mut cfg = config(&["flat:0"], 1);
    cfg.task.episode_s = 1.0;
    cfg
}

fn flat() -> TerrainGenome {
    "flat:0".parse().unwrap()
}

/// Stands in its default pose (action 0), never walks.
fn stand(_obs: &[f32], actions: &mut [f32]) {
    actions.fill(0.0);
}

#[test]
fn a_treat_within_reach_is_fetched_and_far_ones_are_not() {
    // The first rung (0.1 m) lies inside ε = 0.25 m: fetched on the first
    // step by a pup that only stands; 1.55 m and 3 m never are.
    let plan = LadderPlan {
        min: 0.1,
        max: 3.0,
        rungs: 3,
        envs_per_rung: 2,
    };
    let out = run_ladder(&short_episodes(), flat(), &plan, 5, &mut stand).unwrap();
    assert_eq!(out.len(), 6);
    let rungs = plan.distances();
    for (i, o) in out.iter().enumerate() {
        assert_eq!(o.distance, rungs[i / 2], "env {i} starts on its rung");
        assert_eq!(o.success(), i < 2, "env {i} at {} m", o.distance);
    }
    assert!(out.iter().all(|o| o.steps == 50), "one 1-s episode each");
    assert!(out.iter().all(|o| o.end == Some(EpisodeEnd::TimeLimit)));
    let s = ladder_score(&out, 200, 1).unwrap();
    assert_eq!(s.ends.time_limit, 6);
    assert_eq!(s.ends.to_string(), "time limit 6");
    assert_eq!(s.score.censored, Censoring::None);
    assert!(
        s.score.d_star > 0.1 && s.score.d_star < 1.55,
        "d* {} between the rungs",
        s.score
    );
}

#[test]
fn a_standing_pup_is_censored_below_the_ladder() {
    let plan = LadderPlan {
        min: 0.5,
        max: 4.0,
        rungs: 4,
        envs_per_rung: 1,
    };
    let out = run_ladder(&short_episodes(), flat(), &plan, 5, &mut stand).unwrap();
    let s = ladder_score(&out, 200, 1).unwrap();
    assert_eq!(s.score.censored, Censoring::Below);
    assert_eq!(s.score.d_star, 0.5);
    assert!(s.score.to_string().starts_with("≤ 0.50"));
}

#[test]
fn the_same_seed_gives_the_same_episodes_and_another_seed_others() {
    let plan = LadderPlan {
        min: 0.5,
        max: 2.0,
        rungs: 2,
        envs_per_rung: 2,
    };
    let run = |seed| {
        let mut state = 0x9e37_79b9_u64;
        let mut flail = |_: &[f32], a: &mut [f32]| noise(&mut state, a);
        run_ladder(&short_episodes(), flat(), &plan, seed, &mut flail).unwrap()
    };
    let (a, b, c) = (run(11), run(11), run(12));
    assert_eq!(a, b);
    assert_ne!(
        a.iter().map(|o| o.episode_return).collect::<Vec<_>>(),
        c.iter().map(|o| o.episode_return).collect::<Vec<_>>()
    );
}

#[test]
fn every_episode_says_why_it_ended_and_the_score_counts_the_causes() {
    // Every joint driven to the end of its range folds the legs: the pup
    // drops onto its base or tips over long before its 1-s time limit.
    let plan = LadderPlan {
        min: 0.5,
        max: 2.0,
        rungs: 2,
        envs_per_rung: 3,
    };
    let mut collapse = |_: &[f32], a: &mut [f32]| a.fill(10.0);
    let out = run_ladder(&short_episodes(), flat(), &plan, 3, &mut collapse).unwrap();
    for o in &out {
        let end = o.end.expect("every ladder episode ends");
        assert!(
            o.steps < 50 && end != EpisodeEnd::TimeLimit,
            "{o:?}: a collapse is a termination"
        );
    }
    let s = ladder_score(&out, 200, 1).unwrap();
    let counted: u32 = s.ends.by_name().iter().map(|(_, n)| n).sum();
    assert_eq!(counted, 6, "{}", s.ends);
    assert_eq!(s.ends.time_limit, 0);
}

#[test]
fn scoring_grows_the_map_to_hold_the_longest_rung() {
    let cfg = scoring_config(&EnvConfig::default(), flat(), 8, 20.0, 1);
    assert_eq!(cfg.task.curriculum.d_max, 20.0);
    assert!(cfg.map.size >= 44.0, "{}", cfg.map.size);
    assert_eq!((cfg.num_envs, cfg.terrains.len()), (8, 1));
    cfg.validate().unwrap();
    let bad = LadderPlan {
        rungs: 0,
        ..LadderPlan::default()
    };
    let err = run_ladder(&short_episodes(), flat(), &bad, 1, &mut stand).unwrap_err();
    assert!(err.to_string().contains("--rungs"), "{err}");
}

#[test]
fn saturate_stops_once_d_stops_rising_and_scores_where_it_settled() {
    // A pup that only stands misses every treat: d falls from d_init to
    // d_min, never sets a new high after the first round, and the run
    // stops after `patience` more rounds.
    let s = run_saturate(&short_episodes(), flat(), 4, 4.0, 3, 50, 2, &mut stand).unwrap();
    assert_eq!(s.median_by_round.len(), 4, "{:?}", s.median_by_round);
    assert_eq!(s.score.d_star, 0.5);
    assert_eq!(s.treats_per_episode, 0.0);
    assert_eq!(s.episodes, 16);
    // Standing, every episode runs to its time limit.
    assert_eq!(s.ends.time_limit, 16, "{}", s.ends);
    assert_eq!(s.ends.to_string(), "time limit 16");
}
