//! `pedigree sim`: a sim actor. It owns `B` envs on one thread; each control
//! step it writes the batch straight into a loaned obs sample, publishes it,
//! and waits (on a wait set, not spinning) for that step's actions.
//!
//! With `lanes` > 1 the envs are split into that many lanes, each joining the
//! job as an actor of its own (ids `id`, `id + 1`, …). The learner serves each
//! batch as it arrives, so while it computes one lane's actions this thread
//! steps another: sim and learner overlap instead of taking turns.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use pedigree_proto::ipc::{
    read_actions, sim_state_file, ActionHeader, ActionMessage, ActorCurricula, BatchHeader,
    BatchKind, BatchLayout, BatchSectionsMut, Role, SimCounters, FLAG_CONTINUED, FLAG_SAVE_FAILED,
    IPC_LAYOUT_VERSION,
};
use pedigree_proto::{EnvConfig, Name, TerrainGenome, TrainConfig};
use pedigree_sim::{StepBuffers, VecEnv};

use crate::ipc::{self, ActionService, Ipc, ObsService};
use crate::metrics::Reporter;

/// What a sim actor is told on its command line.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Job (service namespace).
    pub job: Name,
    /// Actor id (unique among the job's live sims).
    pub id: u32,
    /// Envs `B`.
    pub envs: usize,
    /// Lanes the envs are split into (1: no overlap); lane `k` joins as
    /// actor `id + k`.
    pub lanes: usize,
    /// Indices into the job's `env.terrains` (empty: all).
    pub terrain_indices: Vec<usize>,
    /// Terrains by kind name (`rough`) or genome (`rough:0.5`), matched
    /// against the job's terrains (for `attach-sim`).
    pub terrain_names: Vec<String>,
    /// Job file (default: the one the learner declares).
    pub config: Option<PathBuf>,
    /// An env file replacing the job's `[env]` (a different layout is
    /// refused by the learner: this is how to check it).
    pub env_override: Option<PathBuf>,
    /// Folder for this actor's metrics CSV.
    pub metrics_dir: Option<PathBuf>,
    /// How long to wait for the learner.
    pub connect_timeout: Duration,
}

/// Picks the job terrains named by `names` (kind, or kind:difficulty).
fn match_terrains(names: &[String], terrains: &[TerrainGenome]) -> Result<Vec<usize>> {
    let mut out = Vec::new();
    for n in names {
        let hits: Vec<usize> = terrains
            .iter()
            .enumerate()
            .filter(|(_, g)| {
                g.kind.name() == n
                    || g.label() == *n
                    || g.to_string() == *n
                    || n.parse::<TerrainGenome>().is_ok_and(|p| {
                        p.kind == g.kind && (p.difficulty - g.difficulty).abs() < 1e-6
                    })
            })
            .map(|(i, _)| i)
            .collect();
        if hits.is_empty() {
            let have: Vec<String> = terrains.iter().map(|g| g.to_string()).collect();
            bail!(
                "--terrain {n}: the job has no such terrain (it has {})",
                have.join(", ")
            );
        }
        out.extend(hits);
    }
    Ok(out)
}

/// The env config of this actor: the job's env with `B` envs cycling over
/// the chosen terrains, seeded apart from the other actors.
fn actor_env(base: &EnvConfig, id: u32, envs: usize, terrains: &[usize]) -> Result<EnvConfig> {
    let mut env = base.clone();
    env.num_envs = envs;
    env.terrains = terrains.iter().map(|&t| base.terrains[t]).collect();
    env.seed = base
        .seed
        .wrapping_add(1_000_003u64.wrapping_mul(id as u64 + 1));
    env.validate()
        .map_err(|e| anyhow!("sim actor {id}: env: {}", e.in_file("<sim actor env>")))?;
    Ok(env)
}

/// Loans one obs sample, lets `fill` write its sections in place, stamps
/// the header (with the send time), sends it and wakes the readers.
/// Returns the send time.
fn publish_batch(
    publisher: &Publisher<Ipc, [u8], BatchHeader>,
    notifier: &Notifier<Ipc>,
    layout: BatchLayout,
    mut header: BatchHeader,
    fill: impl FnOnce(BatchSectionsMut<'_>) -> Result<()>,
) -> Result<u64> {
    let mut s = publisher
        .loan_slice(layout.bytes())
        .map_err(|e| anyhow!("obs loan: {e:?}"))?;
    fill(layout.split_mut(s.payload_mut()).map_err(|e| anyhow!(e))?)?;
    header.sent_ns = ipc::monotonic_ns();
    *s.user_header_mut() = header;
    s.send().map_err(|e| anyhow!("obs send: {e:?}"))?;
    notifier
        .notify()
        .map_err(|e| anyhow!("obs notify: {e:?}"))?;
    Ok(header.sent_ns)
}

/// Envs of lane `k` when `envs` are split into `lanes` (the first ones get
/// the remainder).
fn lane_envs(envs: usize, lanes: usize, k: usize) -> usize {
    envs / lanes + usize::from(k < envs % lanes)
}

/// Writes each env's job terrain index, curriculum distance and terrain
/// level into a batch's sections.
fn label_rows(env: &VecEnv, local_to_job: &[u32], sec: &mut BatchSectionsMut<'_>) {
    for (i, e) in env.envs().iter().enumerate() {
        sec.terrain[i] = local_to_job[e.terrain_id() as usize];
        sec.distance[i] = e.curriculum().distance();
        sec.level[i] = e.level() as u32;
    }
}

/// Writes why each env's episode ended in the step just taken (0 where it
/// goes on), from the flags that step wrote.
fn end_rows(env: &VecEnv, sec: &mut BatchSectionsMut<'_>) {
    for (i, e) in env.envs().iter().enumerate() {
        let ended = sec.terminated[i] != 0 || sec.truncated[i] != 0;
        sec.ended[i] = match e.stats().last_episode_end {
            Some(end) if ended => end.wire_code(),
            _ => 0,
        };
    }
}

/// One lane of a sim actor: its envs, its actor id and its action stream.
struct Lane {
    id: u32,
    env: VecEnv,
    batch: BatchLayout,
    /// Lane terrain index → job terrain index.
    local_to_job: Vec<u32>,
    subscriber: Subscriber<Ipc, [f32], ActionHeader>,
    /// Kept alive for the subscriber and the lane's listener.
    _actions: ActionService,
    seq: u64,
    joined: bool,
    last_hello: Option<Instant>,
    sent_at_ns: u64,
    /// Told to stop (or to leave) by the learner.
    done: bool,
}

/// What every lane shares: the obs stream, the batch header fields and the
/// counters the actor reports.
struct Shared<'a> {
    opts: &'a SimOptions,
    /// The job folder's `checkpoints/`, where each lane keeps its state for
    /// a checkpoint ([`sim_state_file`]).
    checkpoints: PathBuf,
    pid: u32,
    layout_hash: u64,
    obs_dim: usize,
    action_dim: usize,
    publisher: Publisher<Ipc, [u8], BatchHeader>,
    notifier: Notifier<Ipc>,
    resets: u64,
    nan_resets: u64,
    fetches: u64,
}

impl Shared<'_> {
    fn header(&self, lane: &Lane, kind: BatchKind, policy_version: u64) -> BatchHeader {
        BatchHeader {
            layout_version: IPC_LAYOUT_VERSION,
            kind: kind as u32,
            layout_hash: self.layout_hash,
            actor_id: lane.id,
            pid: self.pid,
            seq: lane.seq,
            envs: lane.batch.envs as u32,
            obs_dim: self.obs_dim as u32,
            action_dim: self.action_dim as u32,
            flags: 0,
            policy_version,
            sent_ns: 0,
        }
    }

    fn send_empty(&self, lane: &Lane, kind: BatchKind, flags: u32) -> Result<()> {
        let empty = BatchLayout {
            envs: 0,
            obs_dim: self.obs_dim,
        };
        // `envs` stays the lane's: a hello tells the learner the lane's size.
        let h = BatchHeader {
            flags,
            ..self.header(lane, kind, 0)
        };
        publish_batch(&self.publisher, &self.notifier, empty, h, |_| Ok(())).map(|_| ())
    }

    /// Restarts the lane's episodes with `epoch`, at `curricula` where the
    /// learner hands a predecessor's (or a checkpoint's) on.
    fn restart(lane: &mut Lane, epoch: u64, curricula: Option<ActorCurricula>) -> Result<()> {
        if let Some(c) = curricula {
            let mut snaps = lane.env.snapshot();
            for (snap, (&d, &level)) in snaps.iter_mut().zip(c.distance.iter().zip(&c.level)) {
                snap.distance = d;
                snap.level = level;
            }
            lane.env.restore(&snaps)?;
        }
        lane.env.restart(epoch);
        Ok(())
    }

    /// Loads the lane's state for the checkpoint of `iteration`; says why
    /// not where it cannot.
    fn load(&self, lane: &mut Lane, iteration: u64) -> Result<(), String> {
        let path = self.checkpoints.join(sim_state_file(iteration, lane.id));
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        lane.env
            .load_state(&bytes)
            .map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Publishes the lane's current observations as a fresh batch.
    fn send_fresh(&self, lane: &mut Lane, policy_version: u64, continued: bool) -> Result<()> {
        lane.seq += 1;
        let fresh = BatchHeader {
            flags: if continued { FLAG_CONTINUED } else { 0 },
            ..self.header(lane, BatchKind::Fresh, policy_version)
        };
        let (env, local_to_job, batch) = (&mut lane.env, &lane.local_to_job, lane.batch);
        lane.sent_at_ns =
            publish_batch(&self.publisher, &self.notifier, batch, fresh, |mut sec| {
                env.observe(sec.obs)?;
                sec.reward.fill(0.0);
                sec.terminated.fill(0);
                sec.truncated.fill(0);
                sec.ended.fill(0);
                label_rows(env, local_to_job, &mut sec);
                Ok(())
            })?;
        Ok(())
    }

    /// Handles one action message for `lane`. Returns the batch's round
    /// trip (µs) when the message was a step's actions, `None` otherwise.
    fn handle(&mut self, lane: &mut Lane, h: ActionHeader, payload: &[f32]) -> Result<Option<f64>> {
        let id = lane.id;
        let b = lane.batch.envs;
        let a = self.action_dim;
        // The learner's message is read, not trusted: one it cannot have
        // meant ends this actor with the reason.
        let msg = read_actions(&h, payload, b, a).map_err(|why| anyhow!("sim {id}: {why}"))?;
        match msg {
            ActionMessage::Stop => {
                eprintln!("sim {id}: stopped by the learner");
                lane.done = true;
                Ok(None)
            }
            ActionMessage::Refuse => {
                bail!(
                    "sim {id}: refused by the learner of job {} (see its log)",
                    self.opts.job
                );
            }
            ActionMessage::Restart { epoch, curricula } => {
                lane.joined = true;
                Self::restart(lane, epoch, curricula)?;
                self.send_fresh(lane, h.policy_version, false)?;
                Ok(None)
            }
            ActionMessage::Load {
                iteration,
                curricula,
            } => {
                lane.joined = true;
                let continued = match self.load(lane, iteration) {
                    Ok(()) => {
                        eprintln!(
                            "sim {id}: episodes go on from the checkpoint of iteration {iteration}"
                        );
                        true
                    }
                    Err(why) => {
                        eprintln!("sim {id}: cannot go on with the saved episodes ({why}); starting fresh ones");
                        Self::restart(lane, iteration, curricula)?;
                        false
                    }
                };
                self.send_fresh(lane, h.policy_version, continued)?;
                Ok(None)
            }
            ActionMessage::Save { iteration } => {
                let path = self.checkpoints.join(sim_state_file(iteration, id));
                let flags = match pedigree_learn::checkpoint::write_atomic(
                    &path,
                    &lane.env.save_state(),
                ) {
                    Ok(()) => 0,
                    Err(e) => {
                        eprintln!("sim {id}: cannot save the episodes for the checkpoint of iteration {iteration}: {e}");
                        FLAG_SAVE_FAILED
                    }
                };
                self.send_empty(lane, BatchKind::Saved, flags)?;
                Ok(None)
            }
            ActionMessage::Act { seq, actions } => {
                if seq != lane.seq {
                    // An answer to a batch before a restart: stale.
                    return Ok(None);
                }
                let now = ipc::monotonic_ns();
                let rtt = now
                    .saturating_sub(lane.sent_at_ns)
                    .saturating_sub(h.service_ns);
                lane.seq += 1;
                let step = self.header(lane, BatchKind::Step, h.policy_version);
                let (env, local_to_job, batch) = (&mut lane.env, &lane.local_to_job, lane.batch);
                let mut summary = None;
                lane.sent_at_ns =
                    publish_batch(&self.publisher, &self.notifier, batch, step, |mut sec| {
                        // The envs write their results straight into the sample.
                        summary = Some(env.step(
                            actions,
                            StepBuffers {
                                obs: &mut *sec.obs,
                                reward: &mut *sec.reward,
                                terminated: &mut *sec.terminated,
                                truncated: &mut *sec.truncated,
                                terrain_id: &mut *sec.terrain,
                                final_obs: None,
                            },
                        )?);
                        label_rows(env, local_to_job, &mut sec);
                        end_rows(env, &mut sec);
                        Ok(())
                    })?;
                if let Some(s) = summary {
                    self.resets += s.episodes_ended as u64;
                    self.nan_resets += s.nan_resets as u64;
                    self.fetches += s.fetches as u64;
                }
                Ok(Some(rtt as f64 / 1e3))
            }
        }
    }
}

/// Runs a sim actor until the learner stops it, it is signalled, or the
/// learner goes away.
pub fn run(opts: &SimOptions, stop: Arc<AtomicBool>) -> Result<()> {
    let pid = std::process::id();
    if opts.lanes == 0 || opts.lanes > opts.envs {
        bail!(
            "sim actor {}: {} lanes for {} envs (each lane needs at least one env)",
            opts.id,
            opts.lanes,
            opts.envs
        );
    }
    let last_id = opts.id.checked_add(opts.lanes as u32 - 1).ok_or_else(|| {
        anyhow!(
            "sim actor {}: ids {}..+{} overflow",
            opts.id,
            opts.id,
            opts.lanes
        )
    })?;
    let node = ipc::node(&format!("pedigree-sim-{}-{}", opts.job, opts.id))?;
    ipc::clean_dead_nodes();
    let obs_service = ObsService::open(&node, &opts.job, opts.connect_timeout)?;
    let attrs = obs_service.attributes.clone();
    let config_path = opts
        .config
        .clone()
        .unwrap_or_else(|| PathBuf::from(&attrs.config));
    let job_cfg = TrainConfig::from_file(&config_path)
        .with_context(|| format!("sim actor {}: job file", opts.id))?;
    let base_env = match &opts.env_override {
        Some(p) => EnvConfig::from_file(p)?,
        None => job_cfg.env.clone(),
    };
    // Terrain indices refer to the job's terrains, or to the override's.
    let terrain_base = if opts.env_override.is_some() {
        &base_env
    } else {
        &job_cfg.env
    };
    let mut indices = opts.terrain_indices.clone();
    indices.extend(match_terrains(&opts.terrain_names, &terrain_base.terrains)?);
    if indices.is_empty() {
        indices = (0..terrain_base.terrains.len()).collect();
    }
    for &t in &indices {
        if t >= terrain_base.terrains.len() {
            bail!(
                "sim actor {}: terrain index {t} but the job has {} terrains",
                opts.id,
                terrain_base.terrains.len()
            );
        }
    }
    let waitset = ipc::waitset()?;
    let mut lanes = Vec::with_capacity(opts.lanes);
    // Apart from the lanes: the wait set's guards borrow them.
    let mut listeners: Vec<Listener<Ipc>> = Vec::with_capacity(opts.lanes);
    let mut dims = None;
    for k in 0..opts.lanes {
        let id = opts.id + k as u32;
        let env_cfg = actor_env(
            terrain_base,
            id,
            lane_envs(opts.envs, opts.lanes, k),
            &indices,
        )?;
        let mut env = VecEnv::new(env_cfg)?;
        env.set_threads(1);
        let (b, d, a) = (env.num_envs(), env.obs_dim(), env.action_dim());
        let layout_hash = env.layout().hash();
        // Refused at connect: a different layout never sends a batch.
        attrs.check(&opts.job, layout_hash, d, a)?;
        dims = Some((layout_hash, d, a));
        let actions = ActionService::open(&node, &opts.job, id, pid)?;
        let subscriber = actions
            .pubsub
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow!("action subscriber: {e:?}"))?;
        listeners.push(ipc::listener(&actions.event, "action")?);
        lanes.push(Lane {
            id,
            env,
            batch: BatchLayout {
                envs: b,
                obs_dim: d,
            },
            local_to_job: indices.iter().map(|&t| t as u32).collect(),
            subscriber,
            _actions: actions,
            seq: 0,
            joined: false,
            last_hello: None,
            sent_at_ns: 0,
            done: false,
        });
    }
    let (layout_hash, d, a) = dims.expect("at least one lane");
    let _guards = listeners
        .iter()
        .map(|l| {
            waitset
                .attach_notification(l)
                .map_err(|e| anyhow!("wait set: {e:?}"))
        })
        .collect::<Result<Vec<_>>>()?;
    let largest = lanes.iter().map(|l| l.batch.bytes()).max().unwrap_or(0);
    let mut shared = Shared {
        opts,
        checkpoints: pedigree_learn::RunFolder::new(&attrs.dir).checkpoints(),
        pid,
        layout_hash,
        obs_dim: d,
        action_dim: a,
        publisher: obs_service.publisher(largest)?,
        notifier: obs_service.notifier()?,
        resets: 0,
        nan_resets: 0,
        fetches: 0,
    };
    let mut metrics = Reporter::new(
        &node,
        &opts.job,
        Role::Sim,
        opts.id,
        opts.metrics_dir.as_deref(),
    )?;
    let ids = if opts.lanes == 1 {
        format!("{}", opts.id)
    } else {
        format!("{}..={last_id} ({} lanes)", opts.id, opts.lanes)
    };
    eprintln!(
        "sim {ids} (pid {pid}): {} envs on {:?}, joining job {}",
        opts.envs, indices, opts.job
    );
    loop {
        if stop.load(Ordering::Relaxed) {
            for lane in lanes.iter().filter(|l| !l.done) {
                shared.send_empty(lane, BatchKind::Bye, 0)?;
            }
            eprintln!("sim {ids}: signalled, leaving the job");
            return Ok(());
        }
        if lanes.iter().all(|l| l.done) {
            return Ok(());
        }
        for lane in lanes.iter_mut() {
            if !lane.joined
                && lane
                    .last_hello
                    .is_none_or(|t| t.elapsed() >= Duration::from_millis(500))
            {
                // Repeated until the learner answers: it may not subscribe yet.
                shared.send_empty(lane, BatchKind::Hello, 0)?;
                lane.last_hello = Some(Instant::now());
            }
        }
        let envs = opts.envs as f64;
        let mean_d = lanes
            .iter()
            .flat_map(|l| l.env.envs())
            .map(|e| e.curriculum().distance() as f64)
            .sum::<f64>()
            / envs;
        metrics.counters = SimCounters {
            envs,
            resets: shared.resets as f64,
            nan_resets: shared.nan_resets as f64,
            fetches: shared.fetches as f64,
            mean_d,
            seq: lanes.iter().map(|l| l.seq).sum::<u64>() as f64,
        }
        .values();
        if metrics.tick() && !ipc::pid_alive(attrs.learner_pid) {
            bail!("sim {ids}: the learner (pid {}) is gone", attrs.learner_pid);
        }
        let mut handled = false;
        for lane in lanes.iter_mut().filter(|l| !l.done) {
            // Only the newest message counts: an older one was overtaken.
            let mut message = None;
            while let Some(s) = lane
                .subscriber
                .receive()
                .map_err(|e| anyhow!("action receive: {e:?}"))?
            {
                message = Some(s);
            }
            let Some(msg) = message else { continue };
            handled = true;
            if let Some(rtt_us) = shared.handle(lane, *msg.user_header(), msg.payload())? {
                metrics.add_rtt_us(rtt_us);
                metrics.add_steps(lane.batch.envs as f64);
            }
        }
        if !handled {
            metrics.wait_begin();
            let r = waitset
                .wait_and_process_once_with_timeout(
                    |_| iceoryx2::prelude::CallbackProgression::Stop,
                    Duration::from_millis(200),
                )
                .map_err(|e| anyhow!("wait set: {e:?}"));
            metrics.wait_end();
            r?;
            for l in &listeners {
                ipc::drain(l)?;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::lane_envs;

    #[test]
    fn lanes_share_every_env_and_the_first_take_the_remainder() {
        for (envs, lanes) in [(32, 2), (33, 2), (7, 3), (5, 5), (9, 1)] {
            let split: Vec<usize> = (0..lanes).map(|k| lane_envs(envs, lanes, k)).collect();
            assert_eq!(split.iter().sum::<usize>(), envs, "{split:?}");
            assert!(split.windows(2).all(|w| w[0] >= w[1] && w[0] - w[1] <= 1));
        }
        assert_eq!(
            (0..2).map(|k| lane_envs(33, 2, k)).collect::<Vec<_>>(),
            [17, 16]
        );
    }
}
