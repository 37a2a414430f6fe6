//! `pedigree learn`: the learner process. [`IpcEnv`] presents the attached
//! sim actors as one [`VecEnvironment`] (one segment per actor), so the
//! learning core's runner and session train on them unchanged: actions are
//! served per actor batch as it arrives, the experts' labels are joined
//! with the rollout at the end of the iteration, and actors join and leave
//! at iteration boundaries.
//!
//! | module | holds |
//! | --- | --- |
//! | this one | [`IpcEnv`]: the ports, the env interface the runner drives, `run` |
//! | `roster` | the attached actors: admit, refuse, restart, drop |
//! | `labels` | the label join: which labels a rollout needs, which arrived, copied into it |
//! | `figures` | the learner's own metrics and the curricula's medians |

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
use pedigree_learn::Labeller;
use pedigree_learn::RunFolder;
use pedigree_learn::{EnvSpec, LearnError, RolloutStorage};
use pedigree_proto::ipc::{
    ActionHeader, ActionKind, BatchHeader, BatchKind, BatchLayout, LabelHeader, LabelLayout,
    IPC_LAYOUT_VERSION,
};
use pedigree_proto::{ObsLayout, TerrainGenome, TrainConfig};
use tch::Device;

use crate::ipc::{self, ActionService, Ipc, JobAttributes, LabelService, ObsService};

mod figures;
mod labels;
mod roster;

use figures::{median_distances, spawn_metrics, Figures};
use labels::{ActorSteps, LabelBook, Labels};
use roster::Actor;

type ObsSample = Sample<Ipc, [u8], BatchHeader>;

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
    /// The experts' labels received so far, joined with the rollout at the
    /// end of each iteration.
    labels: LabelBook,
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
            labels: LabelBook::new(cfg.routing(), cfg.experts.len()),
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
    fn record_figures(&self, f: impl FnOnce(&mut Figures)) {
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
            .actors
            .iter()
            .map(|a| ((a.id, a.pid), a.seq()))
            .collect();
        self.labels.retain_from(&current);
        Ok(())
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

    fn labeller(&mut self) -> Option<&mut dyn Labeller> {
        if self.labels.experts() == 0 {
            return None;
        }
        Some(self)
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
        let envs = self
            .actors
            .iter()
            .flat_map(|a| a.groups.iter().zip(&a.distance))
            .map(|(&g, &d)| (g as usize, d));
        median_distances(&self.terrains, envs)
    }

    fn score(&self) -> f64 {
        let m = self.metrics();
        m.iter().map(|(_, v)| v).sum::<f64>() / m.len().max(1) as f64
    }
}

impl IpcEnv {
    /// What the label join needs of each attached actor.
    fn actor_steps(&self) -> Vec<ActorSteps<'_>> {
        self.actors
            .iter()
            .zip(self.segments())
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
                (h.actor_id, h.pid, h.seq),
                h.expert,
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
        let path = e.manifest(i, &opts.config)?;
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
