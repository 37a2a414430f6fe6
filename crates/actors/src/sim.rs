//! `pedigree sim`: a sim actor. It owns `B` envs on one thread; each control
//! step it writes the batch straight into a loaned obs sample, publishes it,
//! and waits (on a wait set, not spinning) for that step's actions.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use pedigree_proto::ipc::{
    ActionKind, BatchHeader, BatchKind, BatchLayout, BatchSectionsMut, Role, IPC_LAYOUT_VERSION,
};
use pedigree_proto::{EnvConfig, TerrainGenome, TrainConfig};
use pedigree_sim::{StepBuffers, VecEnv};

use crate::ipc::{self, ActionService, Ipc, ObsService};
use crate::metrics::Reporter;

/// What a sim actor is told on its command line.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Job (service namespace).
    pub job: String,
    /// Actor id (unique among the job's live sims).
    pub id: u32,
    /// Envs `B`.
    pub envs: usize,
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
                    || format!("{}:{:.2}", g.kind.name(), g.difficulty) == *n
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

/// Runs a sim actor until the learner stops it, it is signalled, or the
/// learner goes away.
pub fn run(opts: &SimOptions, stop: Arc<AtomicBool>) -> Result<()> {
    let pid = std::process::id();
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
    let env_cfg = actor_env(terrain_base, opts.id, opts.envs, &indices)?;
    let mut env = VecEnv::new(env_cfg)?;
    env.set_threads(1);
    let (b, d, a) = (env.num_envs(), env.obs_dim(), env.action_dim());
    let layout_hash = env.layout().hash();
    // Refused at connect: a different layout never sends a batch.
    attrs.check(&opts.job, layout_hash, d, a)?;

    let batch = BatchLayout {
        envs: b,
        obs_dim: d,
    };
    let publisher = obs_service.publisher(batch.bytes())?;
    let notifier = obs_service.notifier()?;
    let actions = ActionService::open(&node, &opts.job, opts.id, pid)?;
    let subscriber = actions
        .pubsub
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("action subscriber: {e:?}"))?;
    let listener = ipc::listener(&actions.event, "action")?;
    let waitset = ipc::waitset()?;
    let _guard = waitset
        .attach_notification(&listener)
        .map_err(|e| anyhow!("wait set: {e:?}"))?;
    let mut metrics = Reporter::new(
        &node,
        &opts.job,
        Role::Sim,
        opts.id,
        opts.metrics_dir.as_deref(),
    )?;

    let header = |kind: BatchKind, seq: u64, policy_version: u64| BatchHeader {
        layout_version: IPC_LAYOUT_VERSION,
        kind: kind as u32,
        layout_hash,
        actor_id: opts.id,
        pid,
        seq,
        envs: b as u32,
        obs_dim: d as u32,
        action_dim: a as u32,
        reserved: 0,
        policy_version,
        sent_ns: 0,
    };
    let empty = BatchLayout {
        envs: 0,
        obs_dim: d,
    };
    let send_empty = |kind: BatchKind, seq: u64| -> Result<()> {
        publish_batch(&publisher, &notifier, empty, header(kind, seq, 0), |_| {
            Ok(())
        })
        .map(|_| ())
    };
    let local_to_job: Vec<u32> = indices.iter().map(|&t| t as u32).collect();
    let mut seq: u64 = 0;
    let mut joined = false;
    let mut last_hello: Option<Instant> = None;
    let mut sent_at_ns = 0u64;
    let (mut resets, mut nan_resets, mut fetches) = (0u64, 0u64, 0u64);
    eprintln!(
        "sim {} (pid {pid}): {b} envs on {:?}, joining job {}",
        opts.id, indices, opts.job
    );
    loop {
        if stop.load(Ordering::Relaxed) {
            send_empty(BatchKind::Bye, seq)?;
            eprintln!("sim {}: signalled, leaving the job", opts.id);
            return Ok(());
        }
        if !joined && last_hello.is_none_or(|t| t.elapsed() >= Duration::from_millis(500)) {
            // Repeated until the learner answers: it may not subscribe yet.
            send_empty(BatchKind::Hello, seq)?;
            last_hello = Some(Instant::now());
        }
        metrics.counters[..6].copy_from_slice(&[
            b as f64,
            resets as f64,
            nan_resets as f64,
            fetches as f64,
            env.envs()
                .iter()
                .map(|e| e.curriculum().distance() as f64)
                .sum::<f64>()
                / b as f64,
            seq as f64,
        ]);
        if metrics.tick() && !ipc::pid_alive(attrs.learner_pid) {
            bail!(
                "sim {}: the learner (pid {}) is gone",
                opts.id,
                attrs.learner_pid
            );
        }
        let mut message = None;
        while let Some(s) = subscriber
            .receive()
            .map_err(|e| anyhow!("action receive: {e:?}"))?
        {
            message = Some(s);
        }
        let Some(msg) = message else {
            metrics.wait_begin();
            let r = ipc::wait_once(&waitset, &listener, Duration::from_millis(200));
            metrics.wait_end();
            r?;
            continue;
        };
        let h = *msg.user_header();
        ipc::check_version("action message", h.layout_version)?;
        match ActionKind::from_u32(h.kind) {
            Some(ActionKind::Stop) => {
                eprintln!("sim {}: stopped by the learner", opts.id);
                return Ok(());
            }
            Some(ActionKind::Refuse) => {
                bail!(
                    "sim {}: refused by the learner of job {} (see its log)",
                    opts.id,
                    opts.job
                );
            }
            Some(ActionKind::Restart) => {
                joined = true;
                let curriculum = msg.payload();
                if curriculum.len() == b {
                    // A predecessor's (or a checkpoint's) curriculum distances.
                    let mut snaps = env.snapshot();
                    for (snap, &d) in snaps.iter_mut().zip(curriculum) {
                        snap.distance = d;
                    }
                    env.restore(&snaps)?;
                } else if !curriculum.is_empty() {
                    bail!(
                        "sim {}: {} curriculum distances for {b} envs",
                        opts.id,
                        curriculum.len()
                    );
                }
                env.restart(h.epoch);
                seq += 1;
                let fresh = header(BatchKind::Fresh, seq, h.policy_version);
                sent_at_ns = publish_batch(&publisher, &notifier, batch, fresh, |sec| {
                    env.observe(sec.obs)?;
                    sec.reward.fill(0.0);
                    sec.terminated.fill(0);
                    sec.truncated.fill(0);
                    for (i, e) in env.envs().iter().enumerate() {
                        sec.terrain[i] = local_to_job[e.terrain_id() as usize];
                        sec.distance[i] = e.curriculum().distance();
                    }
                    Ok(())
                })?;
            }
            Some(ActionKind::Act) => {
                if h.seq != seq {
                    // An answer to a batch before a restart: stale.
                    continue;
                }
                let now = ipc::monotonic_ns();
                let rtt = now.saturating_sub(sent_at_ns).saturating_sub(h.service_ns);
                metrics.add_rtt_us(rtt as f64 / 1e3);
                let acts = msg.payload();
                if acts.len() != b * a {
                    bail!("sim {}: {} actions for {b} envs × {a}", opts.id, acts.len());
                }
                seq += 1;
                let step = header(BatchKind::Step, seq, h.policy_version);
                sent_at_ns = publish_batch(&publisher, &notifier, batch, step, |sec| {
                    // The envs write their results straight into the sample.
                    let summary = env.step(
                        acts,
                        StepBuffers {
                            obs: sec.obs,
                            reward: sec.reward,
                            done: sec.terminated,
                            truncated: sec.truncated,
                            terrain_id: sec.terrain,
                        },
                    )?;
                    for t in sec.terrain.iter_mut() {
                        *t = local_to_job[*t as usize];
                    }
                    for (i, e) in env.envs().iter().enumerate() {
                        sec.distance[i] = e.curriculum().distance();
                    }
                    resets += summary.episodes_ended as u64;
                    nan_resets += summary.nan_resets as u64;
                    fetches += summary.fetches as u64;
                    Ok(())
                })?;
                metrics.add_steps(b as f64);
            }
            None => bail!("sim {}: unknown action kind {}", opts.id, h.kind),
        }
    }
}
