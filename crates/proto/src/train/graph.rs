//! The job as a process graph (`[graph]`, `[[graph.sims]]`).

use serde::{Deserialize, Serialize};

/// A group of identical sim actors of the process graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimGroupConfig {
    /// Actors in the group.
    #[serde(default = "one")]
    pub count: usize,
    /// Envs per actor (`B`).
    pub envs: usize,
    /// Indices into `env.terrains` the actor's envs cycle through (empty:
    /// all of them).
    #[serde(default)]
    pub terrains: Vec<usize>,
}

fn one() -> usize {
    1
}

/// The job as a process graph (`pedigree launch`): sim actors, supervision
/// and the learner's waits. `pedigree train` ignores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraphConfig {
    /// Sim actor groups; empty means one actor holding `env.num_envs` envs
    /// on every terrain.
    pub sims: Vec<SimGroupConfig>,
    /// Lanes per sim actor: its envs split into this many batches that join
    /// as actors of their own (ids `id`, `id + 1`, …), so the sim steps one
    /// lane while the learner serves another. 1: the actor and the learner
    /// take turns.
    pub lanes: usize,
    /// How long the learner waits at the end of an iteration for the
    /// experts' labels, s.
    pub label_timeout_s: f64,
    /// How long the learner waits for a sim actor's step before dropping
    /// it (a live actor that stopped answering), s.
    pub actor_timeout_s: f64,
    /// How long a sim or expert actor waits for the learner at start, s.
    pub connect_timeout_s: f64,
    /// Restarts of one crashed sim or expert actor before the launcher
    /// gives up on it.
    pub restart_limit: u32,
    /// First restart delay, s; doubled at each restart of the same actor.
    pub restart_backoff_s: f64,
    /// Where every process of the graph serves its metrics for Prometheus
    /// (`HOST:FIRST-LAST`, each process taking the first free port; give
    /// as many ports as processes). None by default; `pedigree launch
    /// --metrics-addr` overrides it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub metrics_addr: Option<crate::MetricsAddr>,
}

impl Default for GraphConfig {
    fn default() -> Self {
        GraphConfig {
            sims: Vec::new(),
            lanes: 1,
            label_timeout_s: 30.0,
            actor_timeout_s: 60.0,
            connect_timeout_s: 60.0,
            restart_limit: 5,
            restart_backoff_s: 0.5,
            metrics_addr: None,
        }
    }
}

/// One sim actor of the graph: its id, env count and terrain indices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimActorPlan {
    /// Actor id (0-based, in file order); its lanes take `id..id + lanes`.
    pub id: u32,
    /// Envs `B`, over all lanes.
    pub envs: usize,
    /// Lanes (`graph.lanes`).
    pub lanes: usize,
    /// Indices into `env.terrains`.
    pub terrains: Vec<usize>,
}
