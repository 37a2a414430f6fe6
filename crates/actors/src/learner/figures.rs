//! The learner's own figures: what its metrics thread publishes once a
//! second, and the curriculum's median distance per terrain that the
//! training log records.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pedigree_learn::log::column;
use pedigree_proto::ipc::{LearnerCounters, Role};
use pedigree_proto::{TerrainGenome, TerrainLevelsConfig};

use crate::ipc;
use crate::metrics::Reporter;

/// Figures the learner's metrics thread publishes.
#[derive(Default)]
pub(super) struct Figures {
    pub steps: f64,
    pub rtt_us: Vec<f64>,
    pub waiting: Duration,
    pub counters: LearnerCounters,
}

/// Publishes the learner's metrics once a second from a thread of its own,
/// so the record keeps coming during the (seconds-long) update.
pub(super) fn spawn_metrics(
    job: String,
    dir: PathBuf,
    figures: Arc<Mutex<Figures>>,
    stop: Arc<AtomicBool>,
) {
    std::thread::spawn(move || {
        let Ok(node) = ipc::node(&format!("pedigree-learner-metrics-{job}")) else {
            return;
        };
        let Ok(mut rep) = Reporter::new(&node, &job, Role::Learner, 0, Some(&dir)) else {
            return;
        };
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(250));
            if let Ok(mut f) = figures.lock() {
                rep.add_steps(f.steps);
                for &r in &f.rtt_us {
                    rep.add_rtt_us(r);
                }
                rep.add_wait(f.waiting);
                rep.counters = f.counters.values();
                f.steps = 0.0;
                f.rtt_us.clear();
                f.waiting = Duration::ZERO;
            }
            rep.tick();
        }
    });
}

/// One figure per terrain, `terrain/<kind>:<difficulty>/<metric>`, from
/// `(terrain index, value)` of every env: `summary` of the values of each
/// terrain's envs. Terrains with no env, and envs of an unknown terrain,
/// are left out.
fn per_terrain<T>(
    terrains: &[TerrainGenome],
    envs: impl Iterator<Item = (usize, T)>,
    metric: &str,
    summary: impl Fn(&TerrainGenome, Vec<T>) -> f64,
) -> Vec<(String, f64)> {
    let mut by_terrain: Vec<Vec<T>> = terrains.iter().map(|_| Vec::new()).collect();
    for (t, v) in envs {
        if let Some(values) = by_terrain.get_mut(t) {
            values.push(v);
        }
    }
    terrains
        .iter()
        .zip(by_terrain)
        .filter(|(_, values)| !values.is_empty())
        .map(|(g, values)| (column::terrain(&g.label(), metric), summary(g, values)))
        .collect()
}

/// The median curriculum distance of each terrain's envs, as
/// `terrain/<kind>:<difficulty>/median_d`, from `(terrain index, distance)`
/// of every env; terrains with no env are left out.
pub(super) fn median_distances(
    terrains: &[TerrainGenome],
    envs: impl Iterator<Item = (usize, f32)>,
) -> Vec<(String, f64)> {
    per_terrain(terrains, envs, column::MEDIAN_D, |_, mut d| {
        pedigree_sim::score::median_f32(&mut d) as f64
    })
}

/// The mean difficulty each terrain's envs train on under `levels`, as
/// `terrain/<kind>:<difficulty>/difficulty`, from `(terrain index, level)`
/// of every env; terrains with no env are left out.
pub(super) fn mean_difficulties(
    terrains: &[TerrainGenome],
    levels: &TerrainLevelsConfig,
    envs: impl Iterator<Item = (usize, u32)>,
) -> Vec<(String, f64)> {
    per_terrain(terrains, envs, column::DIFFICULTY, |g, l| {
        let sum: f64 = l
            .iter()
            .map(|&level| levels.level_difficulty(g.difficulty, level as usize) as f64)
            .sum();
        sum / l.len() as f64
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use pedigree_proto::TerrainKind;

    #[test]
    fn mean_difficulties_follow_the_levels_per_terrain() {
        let terrains = [
            TerrainGenome::new(TerrainKind::StairsUp, 0.5, 0),
            TerrainGenome::new(TerrainKind::Rough, 0.4, 0),
            TerrainGenome::new(TerrainKind::Flat, 0.0, 0),
        ];
        let levels = TerrainLevelsConfig {
            levels: 5,
            ..TerrainLevelsConfig::default()
        };
        // Stairs envs on levels 0 and 4 (0 and 0.5), rough on 2 (0.2); an
        // env of an unknown terrain is ignored.
        let envs = [(0, 0), (0, 4), (1, 2), (9, 1)];
        let m = mean_difficulties(&terrains, &levels, envs.into_iter());
        assert_eq!(m.len(), 2);
        assert_eq!(m[0].0, "terrain/stairs_up:0.50/difficulty");
        assert!((m[0].1 - 0.25).abs() < 1e-6);
        assert_eq!(m[1].0, "terrain/rough:0.40/difficulty");
        assert!((m[1].1 - 0.2).abs() < 1e-6);
    }

    #[test]
    fn medians_are_per_terrain_and_empty_terrains_are_left_out() {
        let terrains = [
            TerrainGenome::new(TerrainKind::Flat, 0.0, 0),
            TerrainGenome::new(TerrainKind::Rough, 0.5, 0),
            TerrainGenome::new(TerrainKind::StairsUp, 0.25, 0),
        ];
        let envs = [(0, 1.0), (1, 4.0), (0, 3.0), (1, 2.0), (1, 3.0), (7, 9.0)];
        let m = median_distances(&terrains, envs.into_iter());
        assert_eq!(
            m,
            vec![
                ("terrain/flat:0.00/median_d".to_string(), 2.0),
                ("terrain/rough:0.50/median_d".to_string(), 3.0),
            ]
        );
    }
}
