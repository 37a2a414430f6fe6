//! [`IpcEnv`]: the attached sim actors as one [`VecEnvironment`], one
//! segment per actor, over iceoryx2: the obs stream the actors publish to,
//! an action stream per actor, and the experts' label stream. What the
//! messages mean for membership is the roster's; which labels a rollout
//! gets is the label book's; this file moves the bytes.

use std::collections::HashMap;
use std::fs::OpenOptions;
use std::io::Write;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::PortFactory;
use pedigree_learn::checkpoint::{self, FileRef};
use pedigree_learn::runner::{
    Curricula, EnvStepBuffers, SavedEpisodes, SegmentStep, VecEnvironment,
};
use pedigree_learn::Labeller;
use pedigree_learn::RunFolder;
use pedigree_learn::{EnvSpec, LearnError, RolloutStorage};
use pedigree_proto::ipc::{
    sim_state_file, ActionKind, ActorCurricula, BatchHeader, BatchLayout, LabelHeader,
};
use pedigree_proto::{
    EpisodeEnd, ObsLayout, RecentEnds, TerrainGenome, TerrainLevelsConfig, TrainConfig,
};

use super::figures::{mean_difficulties, median_distances, Figures};
use super::labels::{ActorSteps, LabelBook};
use super::ports::Ports;
use super::roster::Roster;
use crate::drops::{self, DropLog};
use crate::ipc::{self, Ipc, JobAttributes, LabelService, ObsService};

/// The attached sim actors as one vectorised env.
pub struct IpcEnv {
    pub(super) job: String,
    pub(super) node: iceoryx2::node::Node<Ipc>,
    pub(super) spec: EnvSpec,
    pub(super) layout_hash: u64,
    pub(super) obs_sub: Subscriber<Ipc, [u8], BatchHeader>,
    pub(super) obs_listener: Listener<Ipc>,
    pub(super) label_sub: Subscriber<Ipc, [u8], LabelHeader>,
    pub(super) label_listener: Listener<Ipc>,
    pub(super) _labels: LabelService,
    pub(super) obs: ObsService,
    /// The attached actors, with their action ports.
    pub(super) roster: Roster<Ports>,
    /// The experts' labels received so far, joined with the rollout at the
    /// end of each iteration.
    pub(super) labels: LabelBook,
    pub(super) terrains: Vec<TerrainGenome>,
    /// The job's terrain levels, for the difficulty its envs train on.
    pub(super) terrain_levels: TerrainLevelsConfig,
    pub(super) epoch: u64,
    pub(super) policy_version: u64,
    pub(super) label_timeout: Duration,
    pub(super) actor_timeout: Duration,
    pub(super) figures: Arc<Mutex<Figures>>,
    pub(super) membership_log: Option<std::fs::File>,
    /// Lines about unreadable messages, rate-limited per sender.
    pub(super) drops: DropLog,
    pub(super) liveness_checked: Instant,
    /// Why the attached envs' last episodes ended (`episode/ended/<cause>`).
    pub(super) recent_ends: RecentEnds,
    /// The job folder's `checkpoints/`, where the sim actors keep their
    /// states for a checkpoint.
    pub(super) checkpoints: PathBuf,
}

/// Where one actor's envs were in a checkpoint's saved episodes.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct SavedActor {
    id: u32,
    envs: usize,
    /// Its first env's row among the job's envs at the save.
    first_row: usize,
    /// Its state file, where it wrote one.
    file: Option<String>,
}

/// [`SavedEpisodes::index`] of a process graph.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct SavedActors {
    iteration: u64,
    actors: Vec<SavedActor>,
}

pub(super) fn env_err(e: impl std::fmt::Display) -> LearnError {
    LearnError::Env(e.to_string())
}

impl IpcEnv {
    /// Declares the job's obs stream and waits (up to the connect timeout)
    /// for `expect` sim actors to join.
    pub(super) fn new(
        job: &str,
        cfg: &TrainConfig,
        layout: ObsLayout,
        config_path: &Path,
        dir: &Path,
        expect: usize,
        figures: Arc<Mutex<Figures>>,
    ) -> Result<IpcEnv> {
        let node = ipc::node(&format!("pedigree-learner-{job}"))?;
        let cleaned = ipc::clean_dead_nodes();
        if cleaned > 0 {
            eprintln!("learner: removed the resources of {cleaned} dead iceoryx2 node(s)");
        }
        let config = std::fs::canonicalize(config_path)
            .with_context(|| config_path.display().to_string())?
            .display()
            .to_string();
        let obs = ObsService::create(
            &node,
            job,
            JobAttributes {
                layout_hash: layout.hash(),
                obs_dim: layout.obs_dim(),
                action_dim: layout.action_dim(),
                learner_pid: std::process::id(),
                config,
                dir: std::fs::canonicalize(dir)
                    .with_context(|| dir.display().to_string())?
                    .display()
                    .to_string(),
            },
        )?;
        let obs_sub = obs.subscriber()?;
        let obs_listener = obs.listener()?;
        let labels = LabelService::open(&node, job)?;
        let label_sub = labels
            .pubsub
            .subscriber_builder()
            .buffer_size(256)
            .create()
            .map_err(|e| anyhow!("labels subscriber: {e:?}"))?;
        let label_listener = ipc::listener(&labels.event, "labels")?;
        let membership_log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(RunFolder::new(dir).membership_log())
            .ok();
        let mut env = IpcEnv {
            job: job.to_string(),
            node,
            spec: EnvSpec::of_layout(&layout),
            layout_hash: layout.hash(),
            obs_sub,
            obs_listener,
            label_sub,
            label_listener,
            _labels: labels,
            obs,
            roster: Roster::new(layout.hash()),
            labels: LabelBook::new(cfg.routing(), cfg.experts.len()),
            terrains: cfg.env.terrains.clone(),
            terrain_levels: cfg.env.task.terrain_levels.clone(),
            epoch: 0,
            policy_version: 0,
            label_timeout: Duration::from_secs_f64(cfg.graph.label_timeout_s),
            actor_timeout: Duration::from_secs_f64(cfg.graph.actor_timeout_s),
            figures,
            membership_log,
            drops: DropLog::default(),
            liveness_checked: Instant::now(),
            recent_ends: RecentEnds::default(),
            checkpoints: RunFolder::new(dir).checkpoints(),
        };
        let deadline = Instant::now() + Duration::from_secs_f64(cfg.graph.connect_timeout_s);
        // The experts subscribe first: a batch sent before an expert's
        // subscriber exists never reaches it, and its labels would be missing.
        let subscribers = 1 + cfg.experts.len();
        while env.obs.pubsub.dynamic_config().number_of_subscribers() < subscribers {
            if Instant::now() >= deadline {
                bail!(
                    "job {job}: {} of {} expert(s) connected within {:.0} s (see logs/expert-<i>.log)",
                    env.obs.pubsub.dynamic_config().number_of_subscribers() - 1,
                    cfg.experts.len(),
                    cfg.graph.connect_timeout_s
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        eprintln!("learner: job {job} open; waiting for {expect} sim actor(s)");
        while env.roster.members.len() < expect {
            env.poll().map_err(|e| anyhow!("{e}"))?;
            env.admit().map_err(|e| anyhow!("{e}"))?;
            if Instant::now() >= deadline {
                if env.roster.members.is_empty() {
                    bail!(
                        "job {job}: no sim actor joined within {:.0} s",
                        cfg.graph.connect_timeout_s
                    );
                }
                eprintln!(
                    "learner: starting with {} of {expect} sim actors",
                    env.roster.members.len()
                );
                break;
            }
            let _ = env
                .obs_listener
                .timed_wait(|_| {}, Duration::from_millis(100));
        }
        Ok(env)
    }

    pub(super) fn log(&mut self, msg: &str) {
        eprintln!("learner: {msg}");
        if let Some(f) = &mut self.membership_log {
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let _ = writeln!(f, "{now} {msg}");
        }
    }

    /// Logs that `what` (a message) of `sender` was dropped and `why`, at
    /// most once per sender every [`drops::EVERY`], with the count of drops
    /// not written since.
    pub(super) fn log_drop(&mut self, sender: &str, what: &str, why: &str) {
        if let Some(n) = self.drops.note(sender, Instant::now()) {
            self.log(&format!(
                "dropping {what} of {sender}: {why}{}",
                drops::unwritten(n)
            ));
        }
    }

    /// Updates the figures the metrics thread publishes.
    pub(super) fn record_figures(&self, f: impl FnOnce(&mut Figures)) {
        if let Ok(mut g) = self.figures.lock() {
            f(&mut g);
        }
    }
}

/// The expert processes' labels, joined with the rollout: waits up to
/// `graph.label_timeout_s` for missing ones, fails when an expert sent
/// none at all, and trains the rest without BC.
impl Labeller for IpcEnv {
    fn label(&mut self, storage: &mut RolloutStorage) -> Result<(), LearnError> {
        let deadline = Instant::now() + self.label_timeout;
        let mut missing = self.labels.missing(&self.actor_steps(), storage);
        while !missing.is_empty() && Instant::now() < deadline {
            let _ = self
                .label_listener
                .timed_wait(|_| {}, Duration::from_millis(50));
            self.drain_labels()?;
            missing = self.labels.missing(&self.actor_steps(), storage);
        }
        if !missing.is_empty() {
            let silent = self.labels.silent(&missing);
            if !silent.is_empty() {
                return Err(LearnError::Env(format!(
                    "expert(s) {silent:?} of job {} sent no labels within graph.label_timeout_s = {:.1} s: is the expert process running? (its log: logs/expert-<i>.log)",
                    self.job,
                    self.label_timeout.as_secs_f64()
                )));
            }
            self.log(&format!(
                "{} batch labels missing after {:.1} s (an expert restarted?); those samples train without BC",
                missing.len(),
                self.label_timeout.as_secs_f64()
            ));
        }
        self.labels.copy_into(&self.actor_steps(), storage);
        // Keep only what the next iteration can still use (its first obs).
        let current: HashMap<(u32, u32), u64> = self
            .roster
            .members
            .iter()
            .map(|a| ((a.id, a.pid), a.seq()))
            .collect();
        self.labels.retain_from(&current);
        Ok(())
    }
}

impl Drop for IpcEnv {
    fn drop(&mut self) {
        for a in &self.roster.members {
            if !a.gone {
                let _ = self.send(a, ActionKind::Stop, &[]);
            }
        }
    }
}

impl VecEnvironment for IpcEnv {
    fn num_envs(&self) -> usize {
        self.roster.total_envs()
    }

    fn spec(&self) -> EnvSpec {
        self.spec.clone()
    }

    fn observe(&mut self, obs: &mut [f32]) -> Result<(), LearnError> {
        let d = self.spec.obs_dim;
        let mut row = 0;
        for a in &self.roster.members {
            let rows = row * d..(row + a.envs) * d;
            match &a.ports.latest {
                Some(s) => {
                    let layout = BatchLayout {
                        envs: a.envs,
                        obs_dim: d,
                    };
                    let sec = layout.split(s.payload()).map_err(env_err)?;
                    obs[rows].copy_from_slice(sec.obs);
                }
                None => obs[rows].fill(0.0),
            }
            row += a.envs;
        }
        Ok(())
    }

    fn groups(&self, ids: &mut [u32]) {
        let mut row = 0;
        for a in &self.roster.members {
            ids[row..row + a.envs].copy_from_slice(&a.groups);
            row += a.envs;
        }
    }

    fn segments(&self) -> Vec<Range<usize>> {
        self.roster.segments()
    }

    fn submit(&mut self, segment: usize, actions: &[f32]) -> Result<(), LearnError> {
        let a_dim = self.spec.action_dim;
        let rows = self.segments()[segment].clone();
        let a = &self.roster.members[segment];
        if a.gone {
            // Reported as lost by the next `wait_step`.
            self.roster.members[segment].awaiting_since = Some(Instant::now());
            return Ok(());
        }
        let service_us = ipc::monotonic_ns().saturating_sub(a.serve_from_ns) as f64 / 1e3;
        self.send(
            a,
            ActionKind::Act,
            &actions[rows.start * a_dim..rows.end * a_dim],
        )?;
        let a = &mut self.roster.members[segment];
        a.seq_at_step.push(a.seq());
        a.awaiting_since = Some(Instant::now());
        self.record_figures(|f| f.rtt_us.push(service_us));
        Ok(())
    }

    fn wait_step(
        &mut self,
        _actions: &[f32],
        out: EnvStepBuffers<'_>,
    ) -> Result<SegmentStep, LearnError> {
        let d = self.spec.obs_dim;
        loop {
            self.poll()?;
            // Labels are taken as they come, so many actors' worth of an
            // iteration never overflows the labels queue.
            self.drain_labels()?;
            let segments = self.segments();
            for (k, a) in self.roster.members.iter_mut().enumerate() {
                if a.gone && a.awaiting_since.is_some() {
                    a.awaiting_since = None;
                    return Ok(SegmentStep::Lost(k));
                }
                if !a.ready {
                    continue;
                }
                a.ready = false;
                let r = segments[k].clone();
                let s = a
                    .ports
                    .latest
                    .as_ref()
                    .expect("a ready actor holds its batch");
                let layout = BatchLayout {
                    envs: a.envs,
                    obs_dim: d,
                };
                let sec = layout.split(s.payload()).map_err(env_err)?;
                out.obs[r.start * d..r.end * d].copy_from_slice(sec.obs);
                out.reward[r.clone()].copy_from_slice(sec.reward);
                out.terminated[r.clone()].copy_from_slice(sec.terminated);
                out.truncated[r].copy_from_slice(sec.truncated);
                // `read_batch` has checked every code.
                for end in sec
                    .ended
                    .iter()
                    .filter_map(|&c| EpisodeEnd::from_wire_code(c).ok().flatten())
                {
                    self.recent_ends.push(end);
                }
                let envs = a.envs as f64;
                self.record_figures(|f| f.steps += envs);
                return Ok(SegmentStep::Stepped(k));
            }
            // Across calls: with other actors answering, `wait_step`
            // returns often, and a dead one must still be noticed.
            if self.liveness_checked.elapsed() >= Duration::from_millis(100) {
                self.liveness_checked = Instant::now();
                for (i, dead) in self.roster.overdue(self.actor_timeout, ipc::pid_alive) {
                    let (id, pid) = (self.roster.members[i].id, self.roster.members[i].pid);
                    self.log(&format!(
                        "sim {id} (pid {pid}) {}; its rollout of this iteration is discarded",
                        if dead { "died" } else { "stopped answering" }
                    ));
                }
            }
            let t = Instant::now();
            let _ = self
                .obs_listener
                .timed_wait(|_| {}, Duration::from_millis(100));
            let waited = t.elapsed();
            self.record_figures(|f| f.waiting += waited);
        }
    }

    fn begin_iteration(&mut self) -> Result<Option<Vec<Option<usize>>>, LearnError> {
        self.poll()?;
        let (mut origin, dropped) = self.roster.drop_gone(ipc::pid_alive);
        let mut changed = !dropped.is_empty();
        for (a, dead) in dropped {
            self.log(&format!(
                "dropped sim {} (pid {}) at the iteration boundary ({})",
                a.id,
                a.pid,
                if dead {
                    "its process is gone"
                } else {
                    "it left or failed"
                }
            ));
        }
        if self.admit()? {
            changed = true;
        }
        let added = self.roster.total_envs() - origin.len();
        origin.extend(std::iter::repeat_n(None, added));
        let now = ipc::monotonic_ns();
        for a in &mut self.roster.members {
            a.seq_at_step.clear();
            // The batch to act on came before the update: the learner's own
            // service-time figure counts from here, not across the update
            // (the sim still subtracts the whole wait, `received_ns`).
            a.serve_from_ns = now;
        }
        self.policy_version += 1;
        let (actors, envs) = (self.roster.members.len(), self.roster.total_envs());
        self.record_figures(|f| {
            f.counters.envs = envs as f64;
            f.counters.actors = actors as f64;
        });
        Ok(changed.then_some(origin))
    }

    fn labeller(&mut self) -> Option<&mut dyn Labeller> {
        if self.labels.experts() == 0 {
            return None;
        }
        Some(self)
    }
}

impl Curricula for IpcEnv {
    fn restart(&mut self, epoch: u64) -> Result<(), LearnError> {
        self.epoch = epoch;
        for i in 0..self.roster.members.len() {
            if !self.roster.members[i].gone && !self.restart_actor(i)? {
                let (id, pid) = (self.roster.members[i].id, self.roster.members[i].pid);
                self.log(&format!("sim {id} (pid {pid}) did not restart; dropped"));
            }
        }
        Ok(())
    }

    fn save_episodes(
        &mut self,
        dir: &Path,
        stem: &str,
    ) -> Result<Option<SavedEpisodes>, LearnError> {
        // The actors write into their job folder's checkpoints, named by
        // the iteration.
        let same = |p: &Path| std::fs::canonicalize(p).ok();
        let iteration = stem
            .strip_prefix("ckpt_")
            .and_then(|n| n.parse::<u64>().ok());
        let (Some(iteration), true) = (iteration, same(dir) == same(&self.checkpoints)) else {
            return Ok(None);
        };
        self.save_actors(iteration)?;
        let (mut files, mut actors, mut row) = (Vec::new(), Vec::new(), 0);
        let mut unsaved = Vec::new();
        for a in &self.roster.members {
            let file = (!a.gone && a.saved == Some(true)).then(|| sim_state_file(iteration, a.id));
            if let Some(f) = &file {
                let path = dir.join(f);
                let bytes = std::fs::read(&path).map_err(|e| LearnError::io(&path, e))?;
                files.push(FileRef {
                    file: f.clone(),
                    bytes: bytes.len() as u64,
                    sha256: checkpoint::sha256_hex(&bytes),
                });
            } else if !a.gone {
                unsaved.push(format!("sim {} (pid {})", a.id, a.pid));
            }
            actors.push(SavedActor {
                id: a.id,
                envs: a.envs,
                first_row: row,
                file,
            });
            row += a.envs;
        }
        if !unsaved.is_empty() {
            self.log(&format!(
                "{} saved no episodes for the checkpoint of iteration {iteration} (see their logs); a resume starts theirs afresh",
                unsaved.join(", ")
            ));
        }
        let index = serde_json::to_value(SavedActors { iteration, actors })
            .expect("an actor index serialises");
        Ok(Some(SavedEpisodes { files, index }))
    }

    fn load_episodes(
        &mut self,
        dir: &Path,
        saved: &SavedEpisodes,
    ) -> Result<Vec<Option<usize>>, LearnError> {
        let index: SavedActors = serde_json::from_value(saved.index.clone())
            .map_err(|e| LearnError::TrainState(format!("episodes: the sim actors' index: {e}")))?;
        // Every file is checked before any actor is told to load it.
        for f in &saved.files {
            checkpoint::read_file_ref(dir, dir, f)?;
        }
        self.epoch = index.iteration;
        let mut origin = Vec::with_capacity(self.roster.total_envs());
        for i in 0..self.roster.members.len() {
            let (id, pid, envs, gone) = {
                let a = &self.roster.members[i];
                (a.id, a.pid, a.envs, a.gone)
            };
            let entry = index
                .actors
                .iter()
                .find(|s| s.id == id && s.envs == envs && s.file.is_some());
            let rows = match entry {
                _ if gone => None,
                Some(s) => match self.load_actor(i, index.iteration)? {
                    Some(true) => {
                        self.log(&format!(
                            "sim {id} (pid {pid}) goes on with its episodes from {}",
                            s.file.as_deref().unwrap_or_default()
                        ));
                        Some(s.first_row)
                    }
                    Some(false) => {
                        self.log(&format!(
                            "sim {id} (pid {pid}) could not load {} (its log says why); its episodes start afresh",
                            s.file.as_deref().unwrap_or_default()
                        ));
                        None
                    }
                    None => {
                        self.log(&format!("sim {id} (pid {pid}) did not restart; dropped"));
                        None
                    }
                },
                None => {
                    if !self.restart_actor(i)? {
                        self.log(&format!("sim {id} (pid {pid}) did not restart; dropped"));
                    }
                    None
                }
            };
            origin.extend((0..envs).map(|k| rows.map(|r| r + k)));
        }
        Ok(origin)
    }

    fn state(&self) -> serde_json::Value {
        // The curricula live in the sim actors; the batches bring their
        // distances and levels, so a checkpoint keeps them by actor id:
        // `curricula` the distances (as before levels existed), `levels`
        // the terrain levels.
        let carried = self.roster.curricula();
        let distances: HashMap<u32, &[f32]> = carried
            .iter()
            .map(|(&id, c)| (id, &c.distance[..]))
            .collect();
        let levels: HashMap<u32, &[u32]> =
            carried.iter().map(|(&id, c)| (id, &c.level[..])).collect();
        serde_json::json!({ "curricula": distances, "levels": levels })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), LearnError> {
        fn field<T: serde::de::DeserializeOwned>(
            state: &serde_json::Value,
            name: &str,
        ) -> Result<HashMap<u32, Vec<T>>, LearnError> {
            match state.get(name) {
                None => Ok(HashMap::new()),
                Some(v) => serde_json::from_value(v.clone())
                    .map_err(|e| LearnError::Env(format!("checkpoint env state `{name}`: {e}"))),
            }
        }
        let distances: HashMap<u32, Vec<f32>> = field(state, "curricula")?;
        // A checkpoint from before terrain levels has none: level 0.
        let mut levels: HashMap<u32, Vec<u32>> = field(state, "levels")?;
        let mut curricula = HashMap::new();
        for (id, distance) in distances {
            let level = levels
                .remove(&id)
                .unwrap_or_else(|| vec![0; distance.len()]);
            if level.len() != distance.len() {
                return Err(LearnError::Env(format!(
                    "checkpoint env state: sim {id} has {} curriculum distances and {} levels",
                    distance.len(),
                    level.len()
                )));
            }
            curricula.insert(id, ActorCurricula { distance, level });
        }
        self.roster.load_curricula(curricula);
        Ok(())
    }

    fn metrics(&self) -> Vec<(String, f64)> {
        let mut m = self.recent_ends.metrics();
        m.extend(self.medians());
        if self.terrain_levels.enabled() {
            // As `pedigree train` logs it: the mean difficulty each
            // terrain's envs train on now.
            let envs = self.per_env(|c| c.level.as_slice());
            m.extend(mean_difficulties(
                &self.terrains,
                &self.terrain_levels,
                envs,
            ));
        }
        m
    }

    fn score(&self) -> f64 {
        let m = self.medians();
        m.iter().map(|(_, v)| v).sum::<f64>() / m.len().max(1) as f64
    }
}

impl IpcEnv {
    /// The training curriculum's median distance per terrain, from the
    /// latest batches: the figure the job's score is.
    fn medians(&self) -> Vec<(String, f64)> {
        median_distances(&self.terrains, self.per_env(|c| c.distance.as_slice()))
    }

    /// `(terrain index, value)` of every attached env, the value one of
    /// its curricula's fields from the latest batch.
    fn per_env<'a, T: Copy + 'a>(
        &'a self,
        field: impl Fn(&'a ActorCurricula) -> &'a [T] + 'a,
    ) -> impl Iterator<Item = (usize, T)> + 'a {
        self.roster.members.iter().flat_map(move |a| {
            a.groups
                .iter()
                .zip(field(&a.curricula))
                .map(|(&g, &v)| (g as usize, v))
        })
    }

    /// What the label join needs of each attached actor.
    fn actor_steps(&self) -> Vec<ActorSteps<'_>> {
        self.roster
            .members
            .iter()
            .zip(self.roster.segments())
            .filter(|(a, _)| !a.gone)
            .map(|(a, rows)| ActorSteps {
                id: a.id,
                pid: a.pid,
                envs: a.envs,
                rows,
                seq_at_step: &a.seq_at_step,
            })
            .collect()
    }
}
