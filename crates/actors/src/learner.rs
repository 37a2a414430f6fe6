//! `pedigree learn`: the learner process. [`IpcEnv`] presents the attached
//! sim actors as one [`VecEnvironment`] (one segment per actor), so the
//! learning core's runner and session train on them unchanged: actions are
//! served per actor batch as it arrives, the experts' labels are joined
//! with the rollout at the end of the iteration, and actors join and leave
//! at iteration boundaries.

use std::collections::HashMap;
use std::fs::OpenOptions;
use std::io::Write;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::PortFactory;
use iceoryx2::sample::Sample;
use pedigree_learn::checkpoint;
use pedigree_learn::runner::{EnvStepBuffers, SegmentStep, VecEnvironment};
use pedigree_learn::session::{Session, SessionPlan};
use pedigree_learn::RunFolder;
use pedigree_learn::{EnvSpec, LearnError, RolloutStorage};
use pedigree_proto::ipc::{
    ActionHeader, ActionKind, BatchHeader, BatchKind, BatchLayout, LabelHeader, LabelLayout, Role,
    IPC_LAYOUT_VERSION, METRIC_COUNTERS,
};
use pedigree_proto::{ObsLayout, TerrainGenome, TrainConfig};
use tch::Device;

use crate::ipc::{self, ActionService, Ipc, JobAttributes, LabelService, ObsService};
use crate::metrics::Reporter;

type ObsSample = Sample<Ipc, [u8], BatchHeader>;

/// One attached sim actor (one segment of the env rows).
struct Actor {
    id: u32,
    pid: u32,
    envs: usize,
    publisher: Publisher<Ipc, [f32], ActionHeader>,
    notifier: Notifier<Ipc>,
    _service: ActionService,
    /// The batch whose observations the student acts on next.
    latest: Option<ObsSample>,
    received_ns: u64,
    /// Start of the learner's service-time figure for this batch.
    serve_from_ns: u64,
    groups: Vec<u32>,
    distance: Vec<f32>,
    /// Seq of the obs acted on at each step of this iteration.
    seq_at_step: Vec<u64>,
    /// When actions went out and no answer came yet.
    awaiting_since: Option<Instant>,
    /// A step answer received but not yet handed to the runner.
    ready: bool,
    gone: bool,
}

impl Actor {
    fn seq(&self) -> u64 {
        self.latest.as_ref().map_or(0, |s| s.user_header().seq)
    }
}

/// Labels of one batch by one expert.
struct Labels {
    rows: Vec<u32>,
    mu: Vec<f32>,
    sigma: Vec<f32>,
}

/// Figures the learner's metrics thread publishes.
#[derive(Default)]
struct Figures {
    steps: f64,
    rtt_us: Vec<f64>,
    waiting: Duration,
    counters: [f64; METRIC_COUNTERS],
}

/// What the learner needs to know of the job.
#[derive(Debug, Clone)]
pub struct LearnerOptions {
    /// Job (service namespace).
    pub job: String,
    /// The job file.
    pub config: PathBuf,
    /// The job folder: config.toml, metrics.csv, tb/, checkpoints/, metrics/.
    pub dir: PathBuf,
    /// Sim actors to wait for before the first iteration.
    pub expect_sims: usize,
    /// `--resume` as for `pedigree train`.
    pub resume: Option<String>,
    /// Student device.
    pub device: Device,
    /// Code revision (provenance).
    pub code_revision: String,
    /// Override of `budget.iterations`.
    pub iterations: Option<u64>,
    /// Override of `budget.max_minutes`.
    pub max_minutes: Option<f64>,
}

/// The attached sim actors as one vectorised env.
pub struct IpcEnv {
    job: String,
    node: iceoryx2::node::Node<Ipc>,
    spec: EnvSpec,
    layout_hash: u64,
    obs_sub: Subscriber<Ipc, [u8], BatchHeader>,
    obs_listener: Listener<Ipc>,
    label_sub: Subscriber<Ipc, [u8], LabelHeader>,
    label_listener: Listener<Ipc>,
    _labels: LabelService,
    obs: ObsService,
    actors: Vec<Actor>,
    hellos: HashMap<(u32, u32), u32>,
    labels: HashMap<(u32, u32, u64, u32), Labels>,
    /// Job terrain index → expert index.
    routing: Vec<Option<usize>>,
    experts: usize,
    terrains: Vec<TerrainGenome>,
    epoch: u64,
    policy_version: u64,
    label_timeout: Duration,
    actor_timeout: Duration,
    figures: Arc<Mutex<Figures>>,
    membership_log: Option<std::fs::File>,
    liveness_checked: Instant,
    /// Curriculum distances by sim actor id: of actors that left (a
    /// restarted incarnation continues from them) and from a checkpoint.
    curricula: HashMap<u32, Vec<f32>>,
}

fn env_err(e: impl std::fmt::Display) -> LearnError {
    LearnError::Env(e.to_string())
}

impl IpcEnv {
    /// Declares the job's obs stream and waits (up to the connect timeout)
    /// for `expect` sim actors to join.
    fn new(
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
            actors: Vec::new(),
            hellos: HashMap::new(),
            labels: HashMap::new(),
            routing: cfg.routing(),
            experts: cfg.experts.len(),
            terrains: cfg.env.terrains.clone(),
            epoch: 0,
            policy_version: 0,
            label_timeout: Duration::from_secs_f64(cfg.graph.label_timeout_s),
            actor_timeout: Duration::from_secs_f64(cfg.graph.actor_timeout_s),
            figures,
            membership_log,
            liveness_checked: Instant::now(),
            curricula: HashMap::new(),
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
        while env.actors.len() < expect {
            env.poll().map_err(|e| anyhow!("{e}"))?;
            env.admit().map_err(|e| anyhow!("{e}"))?;
            if Instant::now() >= deadline {
                if env.actors.is_empty() {
                    bail!(
                        "job {job}: no sim actor joined within {:.0} s",
                        cfg.graph.connect_timeout_s
                    );
                }
                eprintln!(
                    "learner: starting with {} of {expect} sim actors",
                    env.actors.len()
                );
                break;
            }
            let _ = env
                .obs_listener
                .timed_wait(|_| {}, Duration::from_millis(100));
        }
        Ok(env)
    }

    fn log(&mut self, msg: &str) {
        eprintln!("learner: {msg}");
        if let Some(f) = &mut self.membership_log {
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let _ = writeln!(f, "{now} {msg}");
        }
    }

    fn total_envs(&self) -> usize {
        self.actors.iter().map(|a| a.envs).sum()
    }

    /// Takes every obs message waiting: joins, leaves and step answers.
    fn poll(&mut self) -> Result<(), LearnError> {
        loop {
            let Some(s) = self
                .obs_sub
                .receive()
                .map_err(|e| env_err(format!("obs receive: {e:?}")))?
            else {
                break;
            };
            let h = *s.user_header();
            if h.layout_version != IPC_LAYOUT_VERSION {
                self.log(&format!(
                    "dropping a batch of sim {} (pid {}): IPC layout version {} is not {IPC_LAYOUT_VERSION}",
                    h.actor_id, h.pid, h.layout_version
                ));
                continue;
            }
            let member = self
                .actors
                .iter()
                .position(|a| a.id == h.actor_id && a.pid == h.pid);
            match BatchKind::from_u32(h.kind) {
                Some(BatchKind::Hello)
                    if member.is_none() && !self.hellos.contains_key(&(h.actor_id, h.pid)) =>
                {
                    if h.layout_hash != self.layout_hash {
                        self.log(&format!(
                            "refused sim {} (pid {}): layout hash {:016x} is not the job's {:016x}",
                            h.actor_id, h.pid, h.layout_hash, self.layout_hash
                        ));
                        self.refuse(h.actor_id, h.pid);
                        continue;
                    }
                    self.hellos.insert((h.actor_id, h.pid), h.envs);
                }
                Some(BatchKind::Hello) => {}
                Some(BatchKind::Bye) => {
                    self.hellos.remove(&(h.actor_id, h.pid));
                    if let Some(i) = member {
                        self.actors[i].gone = true;
                        let msg = format!("sim {} (pid {}) left", h.actor_id, h.pid);
                        self.log(&msg);
                    }
                }
                Some(BatchKind::Step | BatchKind::Fresh) => {
                    let Some(i) = member else { continue };
                    if h.layout_hash != self.layout_hash || h.envs as usize != self.actors[i].envs {
                        self.actors[i].gone = true;
                        let msg = format!("sim {} sent a batch that does not fit (layout {:016x}, {} envs); dropped", h.actor_id, h.layout_hash, h.envs);
                        self.log(&msg);
                        continue;
                    }
                    let a = &mut self.actors[i];
                    if a.awaiting_since.is_none() || h.seq != a.seq() + 1 {
                        continue;
                    }
                    let layout = BatchLayout {
                        envs: a.envs,
                        obs_dim: self.spec.obs_dim,
                    };
                    let sec = layout.split(s.payload()).map_err(env_err)?;
                    a.groups.copy_from_slice(sec.terrain);
                    a.distance.copy_from_slice(sec.distance);
                    a.received_ns = ipc::monotonic_ns();
                    a.serve_from_ns = a.received_ns;
                    a.latest = Some(s);
                    a.awaiting_since = None;
                    a.ready = true;
                }
                None => {}
            }
        }
        Ok(())
    }

    fn refuse(&mut self, id: u32, pid: u32) {
        if let Ok(service) = ActionService::open(&self.node, &self.job, id, pid) {
            if let Ok(p) = service.pubsub.publisher_builder().create() {
                if let Ok(mut s) = p.loan_slice(0) {
                    *s.user_header_mut() = ActionHeader {
                        layout_version: IPC_LAYOUT_VERSION,
                        kind: ActionKind::Refuse as u32,
                        layout_hash: self.layout_hash,
                        ..Default::default()
                    };
                    let _ = s.send();
                }
                if let Ok(n) = ipc::notifier(&service.event, "action") {
                    let _ = n.notify();
                }
            }
        }
    }

    fn send(&self, a: &Actor, kind: ActionKind, actions: &[f32]) -> Result<(), LearnError> {
        let mut s = a
            .publisher
            .loan_slice(actions.len())
            .map_err(|e| env_err(format!("actions for sim {}: {e:?}", a.id)))?;
        s.payload_mut().copy_from_slice(actions);
        *s.user_header_mut() = ActionHeader {
            layout_version: IPC_LAYOUT_VERSION,
            kind: kind as u32,
            layout_hash: self.layout_hash,
            seq: a.seq(),
            policy_version: self.policy_version,
            epoch: self.epoch,
            service_ns: ipc::monotonic_ns().saturating_sub(a.received_ns),
        };
        s.send()
            .map_err(|e| env_err(format!("actions for sim {}: {e:?}", a.id)))?;
        a.notifier
            .notify()
            .map_err(|e| env_err(format!("wake-up of sim {}: {e:?}", a.id)))?;
        Ok(())
    }

    /// Sends `Restart` to actor `i` and waits for its fresh batch.
    fn restart_actor(&mut self, i: usize) -> Result<bool, LearnError> {
        let a = &self.actors[i];
        let curriculum = match self.curricula.get(&a.id) {
            Some(d) if d.len() == a.envs => self.curricula.remove(&a.id).unwrap_or_default(),
            _ => Vec::new(),
        };
        let restored = !curriculum.is_empty();
        let a = &self.actors[i];
        self.send(a, ActionKind::Restart, &curriculum)?;
        if restored {
            let (id, pid) = (a.id, a.pid);
            self.log(&format!(
                "sim {id} (pid {pid}) continues the curricula of its predecessor"
            ));
        }
        self.actors[i].awaiting_since = Some(Instant::now());
        let deadline = Instant::now() + self.actor_timeout;
        loop {
            self.poll()?;
            let a = &mut self.actors[i];
            if a.ready {
                a.ready = false;
                return Ok(true);
            }
            if a.gone || !ipc::pid_alive(a.pid) || Instant::now() >= deadline {
                a.gone = true;
                a.awaiting_since = None;
                return Ok(false);
            }
            let _ = self
                .obs_listener
                .timed_wait(|_| {}, Duration::from_millis(50));
        }
    }

    /// Admits the actors that said hello: opens their action streams,
    /// starts their episodes and waits for their first observations.
    fn admit(&mut self) -> Result<bool, LearnError> {
        let mut joined = false;
        let hellos: Vec<((u32, u32), u32)> = self.hellos.drain().collect();
        for ((id, pid), envs) in hellos {
            if !ipc::pid_alive(pid) {
                continue;
            }
            let service = ActionService::open(&self.node, &self.job, id, pid).map_err(env_err)?;
            let publisher = service
                .pubsub
                .publisher_builder()
                .initial_max_slice_len(envs as usize * self.spec.action_dim)
                .create()
                .map_err(|e| env_err(format!("action publisher for sim {id}: {e:?}")))?;
            let notifier =
                ipc::notifier(&service.event, &format!("action (sim {id})")).map_err(env_err)?;
            self.actors.push(Actor {
                id,
                pid,
                envs: envs as usize,
                publisher,
                notifier,
                _service: service,
                latest: None,
                received_ns: 0,
                serve_from_ns: 0,
                groups: vec![0; envs as usize],
                distance: vec![0.0; envs as usize],
                seq_at_step: Vec::new(),
                awaiting_since: None,
                ready: false,
                gone: false,
            });
            let i = self.actors.len() - 1;
            if self.restart_actor(i)? {
                joined = true;
                let total = self.total_envs();
                self.log(&format!(
                    "sim {id} (pid {pid}) joined with {envs} envs: {} actors, {total} envs",
                    self.actors.len()
                ));
            } else {
                self.actors.pop();
                self.log(&format!(
                    "sim {id} (pid {pid}) said hello but never sent observations; dropped"
                ));
            }
        }
        Ok(joined)
    }

    fn record_figures(&self, f: impl FnOnce(&mut Figures)) {
        if let Ok(mut g) = self.figures.lock() {
            f(&mut g);
        }
    }
}

impl Drop for IpcEnv {
    fn drop(&mut self) {
        for a in &self.actors {
            if !a.gone {
                let _ = self.send(a, ActionKind::Stop, &[]);
            }
        }
    }
}

impl VecEnvironment for IpcEnv {
    fn num_envs(&self) -> usize {
        self.total_envs()
    }

    fn spec(&self) -> EnvSpec {
        self.spec.clone()
    }

    fn observe(&mut self, obs: &mut [f32]) -> Result<(), LearnError> {
        let d = self.spec.obs_dim;
        let mut row = 0;
        for a in &self.actors {
            let rows = row * d..(row + a.envs) * d;
            match &a.latest {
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
        for a in &self.actors {
            ids[row..row + a.envs].copy_from_slice(&a.groups);
            row += a.envs;
        }
    }

    fn step(&mut self, _actions: &[f32], _out: EnvStepBuffers<'_>) -> Result<(), LearnError> {
        Err(LearnError::Env(
            "the process graph steps by segment (submit / wait_step), not all at once".into(),
        ))
    }

    fn segments(&self) -> Vec<Range<usize>> {
        let mut row = 0;
        self.actors
            .iter()
            .map(|a| {
                row += a.envs;
                row - a.envs..row
            })
            .collect()
    }

    fn submit(&mut self, segment: usize, actions: &[f32]) -> Result<(), LearnError> {
        let a_dim = self.spec.action_dim;
        let rows = self.segments()[segment].clone();
        let a = &self.actors[segment];
        if a.gone {
            // Reported as lost by the next `wait_step`.
            self.actors[segment].awaiting_since = Some(Instant::now());
            return Ok(());
        }
        let service_us = ipc::monotonic_ns().saturating_sub(a.serve_from_ns) as f64 / 1e3;
        self.send(
            a,
            ActionKind::Act,
            &actions[rows.start * a_dim..rows.end * a_dim],
        )?;
        let a = &mut self.actors[segment];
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
            for (k, a) in self.actors.iter_mut().enumerate() {
                if a.gone && a.awaiting_since.is_some() {
                    a.awaiting_since = None;
                    return Ok(SegmentStep::Lost(k));
                }
                if !a.ready {
                    continue;
                }
                a.ready = false;
                let r = segments[k].clone();
                let s = a.latest.as_ref().expect("a ready actor holds its batch");
                let layout = BatchLayout {
                    envs: a.envs,
                    obs_dim: d,
                };
                let sec = layout.split(s.payload()).map_err(env_err)?;
                out.obs[r.start * d..r.end * d].copy_from_slice(sec.obs);
                out.reward[r.clone()].copy_from_slice(sec.reward);
                out.terminated[r.clone()].copy_from_slice(sec.terminated);
                out.truncated[r].copy_from_slice(sec.truncated);
                let envs = a.envs as f64;
                self.record_figures(|f| f.steps += envs);
                return Ok(SegmentStep::Stepped(k));
            }
            // Across calls: with other actors answering, `wait_step`
            // returns often, and a dead one must still be noticed.
            if self.liveness_checked.elapsed() >= Duration::from_millis(100) {
                self.liveness_checked = Instant::now();
                for i in 0..self.actors.len() {
                    let a = &self.actors[i];
                    let Some(since) = a.awaiting_since else {
                        continue;
                    };
                    let dead = !ipc::pid_alive(a.pid);
                    if dead || since.elapsed() >= self.actor_timeout {
                        let (id, pid) = (a.id, a.pid);
                        self.actors[i].gone = true;
                        self.log(&format!(
                            "sim {id} (pid {pid}) {}; its rollout of this iteration is discarded",
                            if dead { "died" } else { "stopped answering" }
                        ));
                    }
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
        let old = self.segments();
        let mut origin: Vec<Option<usize>> = Vec::new();
        let mut changed = false;
        let mut next = Vec::new();
        let mut dropped = Vec::new();
        for (a, rows) in std::mem::take(&mut self.actors).into_iter().zip(old) {
            let dead = !ipc::pid_alive(a.pid);
            if a.gone || dead {
                changed = true;
                if a.latest.is_some() {
                    self.curricula.insert(a.id, a.distance.clone());
                }
                dropped.push(format!(
                    "dropped sim {} (pid {}) at the iteration boundary ({})",
                    a.id,
                    a.pid,
                    if dead {
                        "its process is gone"
                    } else {
                        "it left or failed"
                    }
                ));
            } else {
                origin.extend(rows.map(Some));
                next.push(a);
            }
        }
        self.actors = next;
        for msg in dropped {
            self.log(&msg);
        }
        if self.admit()? {
            changed = true;
        }
        let added = self.total_envs() - origin.len();
        origin.extend(std::iter::repeat_n(None, added));
        let now = ipc::monotonic_ns();
        for a in &mut self.actors {
            a.seq_at_step.clear();
            // The batch to act on came before the update: the learner's own
            // service-time figure counts from here, not across the update
            // (the sim still subtracts the whole wait, `received_ns`).
            a.serve_from_ns = now;
        }
        self.policy_version += 1;
        let (actors, envs) = (self.actors.len(), self.total_envs());
        self.record_figures(|f| {
            f.counters[1] = envs as f64;
            f.counters[2] = actors as f64;
        });
        Ok(changed.then_some(origin))
    }

    fn fill_labels(&mut self, storage: &mut RolloutStorage) -> Result<bool, LearnError> {
        if self.experts == 0 {
            return Ok(false);
        }
        let (n, a_dim) = (storage.envs, storage.action_dim);
        let segments = self.segments();
        // (actor index, step, expert) → labels still missing.
        let needed = |env: &IpcEnv, storage: &RolloutStorage| -> Vec<(usize, usize, usize)> {
            let mut out = Vec::new();
            for (k, a) in env.actors.iter().enumerate() {
                if a.gone {
                    continue;
                }
                for (t, &seq) in a.seq_at_step.iter().enumerate() {
                    let mut want = vec![false; env.experts];
                    for row in segments[k].clone() {
                        if let Some(Some(e)) = env.routing.get(storage.groups[t * n + row] as usize)
                        {
                            want[*e] = true;
                        }
                    }
                    for (e, w) in want.into_iter().enumerate() {
                        if w && !env.labels.contains_key(&(a.id, a.pid, seq, e as u32)) {
                            out.push((k, t, e));
                        }
                    }
                }
            }
            out
        };
        let deadline = Instant::now() + self.label_timeout;
        let mut missing = needed(self, storage);
        while !missing.is_empty() && Instant::now() < deadline {
            let _ = self
                .label_listener
                .timed_wait(|_| {}, Duration::from_millis(50));
            self.drain_labels()?;
            missing = needed(self, storage);
        }
        if !missing.is_empty() {
            let mut by_expert = vec![0usize; self.experts];
            for &(_, _, e) in &missing {
                by_expert[e] += 1;
            }
            let silent: Vec<usize> = (0..self.experts)
                .filter(|&e| by_expert[e] > 0 && !self.labels.keys().any(|k| k.3 == e as u32))
                .collect();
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
        for (k, a) in self.actors.iter().enumerate() {
            if a.gone {
                continue;
            }
            let first = segments[k].start;
            for (t, &seq) in a.seq_at_step.iter().enumerate() {
                for e in 0..self.experts as u32 {
                    let Some(l) = self.labels.get(&(a.id, a.pid, seq, e)) else {
                        continue;
                    };
                    for (j, &row) in l.rows.iter().enumerate() {
                        let i = t * n + first + row as usize;
                        if row as usize >= a.envs {
                            continue;
                        }
                        storage.expert_mu[i * a_dim..(i + 1) * a_dim]
                            .copy_from_slice(&l.mu[j * a_dim..(j + 1) * a_dim]);
                        storage.expert_sigma[i * a_dim..(i + 1) * a_dim]
                            .copy_from_slice(&l.sigma[j * a_dim..(j + 1) * a_dim]);
                        storage.label_mask[i] = 1.0;
                    }
                }
            }
        }
        // Keep only what the next iteration can still use (its first obs).
        let current: HashMap<(u32, u32), u64> = self
            .actors
            .iter()
            .map(|a| ((a.id, a.pid), a.seq()))
            .collect();
        self.labels
            .retain(|k, _| current.get(&(k.0, k.1)).is_some_and(|&s| k.2 >= s));
        Ok(true)
    }

    fn restart(&mut self, epoch: u64) -> Result<(), LearnError> {
        self.epoch = epoch;
        for i in 0..self.actors.len() {
            if !self.actors[i].gone && !self.restart_actor(i)? {
                let (id, pid) = (self.actors[i].id, self.actors[i].pid);
                self.log(&format!("sim {id} (pid {pid}) did not restart; dropped"));
            }
        }
        Ok(())
    }

    fn state(&self) -> serde_json::Value {
        // The curricula live in the sim actors; the batches bring their
        // distances, so a checkpoint keeps them by actor id.
        let mut curricula = self.curricula.clone();
        for a in &self.actors {
            if a.latest.is_some() {
                curricula.insert(a.id, a.distance.clone());
            }
        }
        serde_json::json!({ "curricula": curricula })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), LearnError> {
        if let Some(c) = state.get("curricula") {
            self.curricula = serde_json::from_value(c.clone())
                .map_err(|e| LearnError::Env(format!("checkpoint env state `curricula`: {e}")))?;
        }
        Ok(())
    }

    fn metrics(&self) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        for (t, g) in self.terrains.iter().enumerate() {
            let mut d: Vec<f32> = Vec::new();
            for a in &self.actors {
                for (k, &grp) in a.groups.iter().enumerate() {
                    if grp as usize == t {
                        d.push(a.distance[k]);
                    }
                }
            }
            if d.is_empty() {
                continue;
            }
            d.sort_by(f32::total_cmp);
            let median = if d.len() % 2 == 1 {
                d[d.len() / 2]
            } else {
                0.5 * (d[d.len() / 2 - 1] + d[d.len() / 2])
            };
            out.push((
                format!("terrain/{}:{:.2}/median_d", g.kind.name(), g.difficulty),
                median as f64,
            ));
        }
        out
    }

    fn score(&self) -> f64 {
        let m = self.metrics();
        m.iter().map(|(_, v)| v).sum::<f64>() / m.len().max(1) as f64
    }
}

impl IpcEnv {
    fn drain_labels(&mut self) -> Result<(), LearnError> {
        let _ = self.label_listener.try_wait(|_| {});
        while let Some(s) = self
            .label_sub
            .receive()
            .map_err(|e| env_err(format!("labels receive: {e:?}")))?
        {
            let h = *s.user_header();
            if h.layout_version != IPC_LAYOUT_VERSION
                || h.action_dim as usize != self.spec.action_dim
            {
                continue;
            }
            let layout = LabelLayout {
                count: h.count as usize,
                action_dim: h.action_dim as usize,
            };
            let (rows, mu, sigma) = layout.split(s.payload()).map_err(env_err)?;
            self.labels.insert(
                (h.actor_id, h.pid, h.seq, h.expert),
                Labels {
                    rows: rows.to_vec(),
                    mu: mu.to_vec(),
                    sigma: sigma.to_vec(),
                },
            );
        }
        Ok(())
    }
}

/// Publishes the learner's metrics once a second from a thread of its own,
/// so the record keeps coming during the (seconds-long) update.
fn spawn_metrics(job: String, dir: PathBuf, figures: Arc<Mutex<Figures>>, stop: Arc<AtomicBool>) {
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
                rep.counters = f.counters;
                f.steps = 0.0;
                f.rtt_us.clear();
                f.waiting = Duration::ZERO;
            }
            rep.tick();
        }
    });
}

/// Runs the learner of a job until its budget is spent or it is signalled;
/// then tells the sim actors to stop.
pub fn run(opts: &LearnerOptions, stop: Arc<AtomicBool>) -> Result<()> {
    let mut cfg = TrainConfig::from_file(&opts.config)?;
    if let Some(i) = opts.iterations {
        cfg.budget.iterations = i;
    }
    if let Some(m) = opts.max_minutes {
        cfg.budget.max_minutes = Some(m);
    }
    cfg.validate()
        .map_err(|e| e.in_file(&opts.config))
        .context("after command-line overrides")?;
    pedigree_proto::ipc::check_job_name(&opts.job).map_err(|e| anyhow!(e))?;
    tch::set_num_threads(cfg.torch_threads as i32);
    std::fs::create_dir_all(&opts.dir).with_context(|| opts.dir.display().to_string())?;
    let plan = SessionPlan::new(
        opts.dir.clone(),
        opts.resume.as_deref(),
        opts.device,
        &opts.code_revision,
        &opts.config,
    )?;
    let figures = Arc::new(Mutex::new(Figures::default()));
    let metrics_stop = Arc::new(AtomicBool::new(false));
    spawn_metrics(
        opts.job.clone(),
        RunFolder::new(&opts.dir).process_metrics(),
        figures.clone(),
        metrics_stop.clone(),
    );
    let layout = pedigree_sim::VecEnv::layout_of(&cfg.env)?;
    let spec = EnvSpec::of_layout(&layout);
    // Parents are checked before anything waits on the graph, so a missing
    // or mismatched one fails at once.
    let mut parents = Vec::new();
    for (i, e) in cfg.experts.iter().enumerate() {
        let field = format!("experts[{i}].checkpoint");
        let path = e
            .checkpoint
            .local(&field)
            .map_err(|e| e.in_file(&opts.config))?;
        let loaded = checkpoint::load(path, &spec, Device::Cpu)
            .with_context(|| format!("{}: experts[{i}]", opts.config.display()))?;
        parents.push(loaded.manifest.weights.sha256.clone());
    }
    let env = IpcEnv::new(
        &opts.job,
        &cfg,
        layout,
        &opts.config,
        &opts.dir,
        opts.expect_sims,
        figures.clone(),
    )?;
    let mut session = Session::open(&cfg, env, Vec::new(), parents, plan)?;
    let result = session.run(&stop, |rep| {
        if let Ok(mut f) = figures.lock() {
            let u = &rep.update;
            f.counters[0] = rep.iteration as f64;
            f.counters[3] = u.bc_weight;
            f.counters[4] = u.learning_rate;
            f.counters[5] = u.surrogate;
            f.counters[6] = u.bc_mu;
            f.counters[7] = u.value;
        }
    });
    metrics_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    result?;
    Ok(())
}
