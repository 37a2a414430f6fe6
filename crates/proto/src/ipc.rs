//! The wire contracts of one training job's process graph (iceoryx2 shared
//! memory on one host).
//!
//! # Services
//!
//! Every service of job `J` is named `pedigree/J/<stream>`:
//!
//! | stream | pattern | publishers → subscribers | payload |
//! | --- | --- | --- | --- |
//! | `obs` | pub/sub + event | every sim actor → learner, experts | [`BatchHeader`] + obs batch bytes |
//! | `actions/<id>-<pid>` | pub/sub + event | learner → that sim actor | [`ActionHeader`] + `[B·A] f32` |
//! | `labels` | pub/sub + event | every expert → learner | [`LabelHeader`] + label bytes |
//! | `metrics` | pub/sub | every process → `pedigree top`, launcher | [`MetricsRecord`] |
//!
//! The learner creates `obs` with the attributes `layout_hash` (16 hex
//! digits), `obs_dim`, `action_dim`, `learner_pid` and `config` (the job
//! file). A sim or expert actor compares them with its own layout when it
//! opens the service and refuses to connect on a mismatch, naming both
//! hashes; the learner also drops any batch whose header disagrees.
//!
//! # Obs batch bytes (`B` envs, `D` obs)
//!
//! One loaned sample; the sim writes the envs' state straight into it.
//! Sections follow each other in this order, each starting at a multiple of
//! 4 bytes (the payload itself is 8-aligned):
//!
//! | section | type | length |
//! | --- | --- | --- |
//! | obs | f32 | B·D (row-major, env-minor) |
//! | reward (of the step that led here) | f32 | B |
//! | distance (curriculum d) | f32 | B |
//! | terrain (index into the job's `env.terrains`) | u32 | B |
//! | level (terrain level, `task.terrain_levels`; 0 when off) | u32 | B |
//! | terminated | u8 | B |
//! | truncated | u8 | B |
//! | ended (why the episode ended this step: 0 when it goes on, else [`EpisodeEnd::wire_code`]) | u8 | B |
//!
//! # Label bytes (`K` labelled envs, `A` actions)
//!
//! | section | type | length |
//! | --- | --- | --- |
//! | env index (row in the obs batch) | u32 | K |
//! | μ_E | f32 | K·A |
//! | σ_E | f32 | K·A |

// `Pod` proves at compile time that a header has no padding, so every
// byte of it in shared memory is a field.
use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use crate::episode::EpisodeEnd;

/// Version of every layout in this module; bumped on any change.
pub const IPC_LAYOUT_VERSION: u32 = 3;

/// `pedigree/<job>/<stream>`.
pub fn service_name(job: &str, stream: &str) -> String {
    format!("pedigree/{job}/{stream}")
}

/// The actions stream of one sim actor incarnation.
pub fn actions_stream(actor_id: u32, pid: u32) -> String {
    format!("actions/{actor_id}-{pid}")
}

/// What an obs batch is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum BatchKind {
    /// A sim actor asks to join; no payload sections are meaningful.
    Hello = 0,
    /// The result of a step: rewards and flags of that step, then the
    /// observations (after automatic resets) to act on.
    Step = 1,
    /// Fresh episodes after a start or restart command: observations only.
    Fresh = 2,
    /// The actor leaves (SIGINT/SIGTERM or a stop command).
    Bye = 3,
}

impl BatchKind {
    /// Parses the header field.
    pub fn from_u32(v: u32) -> Option<BatchKind> {
        Some(match v {
            0 => BatchKind::Hello,
            1 => BatchKind::Step,
            2 => BatchKind::Fresh,
            3 => BatchKind::Bye,
            _ => return None,
        })
    }
}

/// Header of an obs batch (the iceoryx2 user header).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend, Pod, Zeroable)]
#[repr(C)]
#[type_name("pedigree::BatchHeader")]
pub struct BatchHeader {
    /// [`IPC_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// A [`BatchKind`].
    pub kind: u32,
    /// The observation layout hash ([`crate::ObsLayout::hash`]).
    pub layout_hash: u64,
    /// Sim actor id.
    pub actor_id: u32,
    /// Its process id (tells incarnations of one id apart).
    pub pid: u32,
    /// Step sequence number within this incarnation.
    pub seq: u64,
    /// Envs `B`.
    pub envs: u32,
    /// Observation size `D`.
    pub obs_dim: u32,
    /// Action size `A`.
    pub action_dim: u32,
    /// Padding (keeps the layout explicit).
    pub reserved: u32,
    /// Policy version (learner iteration) of the actions this step used.
    pub policy_version: u64,
    /// `CLOCK_MONOTONIC` at send, ns.
    pub sent_ns: u64,
}

impl BatchHeader {
    /// The sender as logs name it, `sim <id> (pid <pid>)`.
    pub fn sender(&self) -> String {
        format!("sim {} (pid {})", self.actor_id, self.pid)
    }
}

/// What an action message tells a sim actor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ActionKind {
    /// Step with these actions (answers batch `seq`).
    Act = 0,
    /// Start (or restart) every episode with `epoch`, then send a
    /// [`BatchKind::Fresh`] batch.
    Restart = 1,
    /// Leave the job and exit.
    Stop = 2,
    /// Refused: the learner does not accept this actor (see the log).
    Refuse = 3,
}

impl ActionKind {
    /// Parses the header field.
    pub fn from_u32(v: u32) -> Option<ActionKind> {
        Some(match v {
            0 => ActionKind::Act,
            1 => ActionKind::Restart,
            2 => ActionKind::Stop,
            3 => ActionKind::Refuse,
            _ => return None,
        })
    }
}

/// Header of an action message; the payload is `[B·A] f32` for
/// [`ActionKind::Act`], empty or `[2·B] f32` (curriculum distances, then
/// terrain levels) for [`ActionKind::Restart`], and empty otherwise.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend, Pod, Zeroable)]
#[repr(C)]
#[type_name("pedigree::ActionHeader")]
pub struct ActionHeader {
    /// [`IPC_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// An [`ActionKind`].
    pub kind: u32,
    /// The learner's layout hash.
    pub layout_hash: u64,
    /// The obs batch these actions answer.
    pub seq: u64,
    /// Policy version (learner iteration).
    pub policy_version: u64,
    /// Restart epoch (for [`ActionKind::Restart`]).
    pub epoch: u64,
    /// Time the learner spent between receiving the batch and sending
    /// these actions, ns: the sim subtracts it to get the transport's
    /// round trip.
    pub service_ns: u64,
}

/// Header of a label message.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend, Pod, Zeroable)]
#[repr(C)]
#[type_name("pedigree::LabelHeader")]
pub struct LabelHeader {
    /// [`IPC_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Expert index (into the job's `[[experts]]`).
    pub expert: u32,
    /// Sim actor id of the labelled batch.
    pub actor_id: u32,
    /// Its pid.
    pub pid: u32,
    /// Sequence number of the labelled batch.
    pub seq: u64,
    /// Labelled envs `K`.
    pub count: u32,
    /// Action size `A`.
    pub action_dim: u32,
}

/// The most envs one actor may bring. A hello claiming more is refused:
/// the learner sizes its rollout by it, and the sizes below must not
/// overflow.
pub const MAX_ENVS_PER_ACTOR: usize = 1 << 16;

/// Byte offsets of the sections of an obs batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchLayout {
    /// Envs `B`.
    pub envs: usize,
    /// Observation size `D`.
    pub obs_dim: usize,
}

/// Mutable views of an obs batch's sections.
pub struct BatchSectionsMut<'a> {
    /// `[B·D]`.
    pub obs: &'a mut [f32],
    /// `[B]`.
    pub reward: &'a mut [f32],
    /// `[B]`.
    pub distance: &'a mut [f32],
    /// `[B]`.
    pub terrain: &'a mut [u32],
    /// `[B]`.
    pub level: &'a mut [u32],
    /// `[B]`.
    pub terminated: &'a mut [u8],
    /// `[B]`.
    pub truncated: &'a mut [u8],
    /// `[B]`: 0, or the [`EpisodeEnd::wire_code`] of the episode that
    /// ended this step.
    pub ended: &'a mut [u8],
}

/// Views of an obs batch's sections.
#[derive(Debug)]
pub struct BatchSections<'a> {
    /// `[B·D]`.
    pub obs: &'a [f32],
    /// `[B]`.
    pub reward: &'a [f32],
    /// `[B]`.
    pub distance: &'a [f32],
    /// `[B]`.
    pub terrain: &'a [u32],
    /// `[B]`.
    pub level: &'a [u32],
    /// `[B]`.
    pub terminated: &'a [u8],
    /// `[B]`.
    pub truncated: &'a [u8],
    /// `[B]`: 0, or the [`EpisodeEnd::wire_code`] of the episode that
    /// ended this step ([`read_batch`] has checked every byte).
    pub ended: &'a [u8],
}

impl BatchLayout {
    /// Payload bytes.
    pub fn bytes(&self) -> usize {
        self.checked_bytes().expect("a batch layout within usize")
    }

    /// Payload bytes, or `None` when they overflow (sizes from a header).
    pub fn checked_bytes(&self) -> Option<usize> {
        let b = self.envs;
        let words = b
            .checked_mul(self.obs_dim)?
            .checked_add(b.checked_mul(4)?)?;
        words
            .checked_mul(4)?
            // The three flag sections, padded to a word.
            .checked_add(b.checked_mul(3)?.checked_add(3)? / 4 * 4)
    }

    /// `checked_bytes`, or the error a receiver reports.
    fn need(&self, got: usize) -> Result<usize, String> {
        let (b, d) = (self.envs, self.obs_dim);
        match self.checked_bytes() {
            Some(n) if got >= n => Ok(n),
            Some(n) => Err(format!(
                "obs batch of {got} bytes, {n} expected for {b} envs × {d} obs"
            )),
            None => Err(format!("obs batch of {b} envs × {d} obs overflows")),
        }
    }

    /// Splits a payload of [`BatchLayout::bytes`] bytes (4-aligned).
    pub fn split_mut<'a>(&self, buf: &'a mut [u8]) -> Result<BatchSectionsMut<'a>, String> {
        let (b, d) = (self.envs, self.obs_dim);
        self.need(buf.len())?;
        let (words, flags) = buf.split_at_mut(4 * (b * d + 4 * b));
        let words: &mut [u32] =
            bytemuck::try_cast_slice_mut(words).map_err(|e| format!("obs batch: {e}"))?;
        let (obs, rest) = words.split_at_mut(b * d);
        let (reward, rest) = rest.split_at_mut(b);
        let (distance, rest) = rest.split_at_mut(b);
        let (terrain, level) = rest.split_at_mut(b);
        let (terminated, rest) = flags.split_at_mut(b);
        let (truncated, rest) = rest.split_at_mut(b);
        Ok(BatchSectionsMut {
            obs: bytemuck::cast_slice_mut(obs),
            reward: bytemuck::cast_slice_mut(reward),
            distance: bytemuck::cast_slice_mut(distance),
            terrain,
            level,
            terminated,
            truncated,
            ended: &mut rest[..b],
        })
    }

    /// Splits a received payload.
    pub fn split<'a>(&self, buf: &'a [u8]) -> Result<BatchSections<'a>, String> {
        let (b, d) = (self.envs, self.obs_dim);
        self.need(buf.len())?;
        let (words, flags) = buf.split_at(4 * (b * d + 4 * b));
        let words: &[u32] =
            bytemuck::try_cast_slice(words).map_err(|e| format!("obs batch: {e}"))?;
        let (obs, rest) = words.split_at(b * d);
        let (reward, rest) = rest.split_at(b);
        let (distance, rest) = rest.split_at(b);
        let (terrain, level) = rest.split_at(b);
        let (terminated, rest) = flags.split_at(b);
        let (truncated, rest) = rest.split_at(b);
        Ok(BatchSections {
            obs: bytemuck::cast_slice(obs),
            reward: bytemuck::cast_slice(reward),
            distance: bytemuck::cast_slice(distance),
            terrain,
            level,
            terminated,
            truncated,
            ended: &rest[..b],
        })
    }
}

/// A label message's sections: env index, μ_E, σ_E.
pub type LabelSections<'a> = (&'a [u32], &'a [f32], &'a [f32]);

/// A label message's sections, writable.
pub type LabelSectionsMut<'a> = (&'a mut [u32], &'a mut [f32], &'a mut [f32]);

/// Byte offsets of a label message's sections.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LabelLayout {
    /// Labelled envs `K`.
    pub count: usize,
    /// Action size `A`.
    pub action_dim: usize,
}

impl LabelLayout {
    /// Payload bytes.
    pub fn bytes(&self) -> usize {
        self.checked_bytes().expect("a label layout within usize")
    }

    /// Payload bytes, or `None` when they overflow (sizes from a header).
    pub fn checked_bytes(&self) -> Option<usize> {
        let k = self.count;
        k.checked_mul(self.action_dim)?
            .checked_mul(2)?
            .checked_add(k)?
            .checked_mul(4)
    }

    /// `checked_bytes`, or the error a receiver reports.
    fn need(&self, got: usize) -> Result<usize, String> {
        let (k, a) = (self.count, self.action_dim);
        match self.checked_bytes() {
            Some(n) if got >= n => Ok(n),
            Some(n) => Err(format!(
                "label message of {got} bytes, {n} expected for {k} labels × {a} actions"
            )),
            None => Err(format!(
                "label message of {k} labels × {a} actions overflows"
            )),
        }
    }

    /// Splits a payload into (env index, μ_E, σ_E).
    pub fn split_mut<'a>(&self, buf: &'a mut [u8]) -> Result<LabelSectionsMut<'a>, String> {
        let (k, a) = (self.count, self.action_dim);
        let need = self.need(buf.len())?;
        let words: &mut [u32] = bytemuck::try_cast_slice_mut(&mut buf[..need])
            .map_err(|e| format!("label message: {e}"))?;
        let (idx, rest) = words.split_at_mut(k);
        let (mu, sigma) = rest.split_at_mut(k * a);
        Ok((
            idx,
            bytemuck::cast_slice_mut(mu),
            bytemuck::cast_slice_mut(sigma),
        ))
    }

    /// Splits a received payload into (env index, μ_E, σ_E).
    pub fn split<'a>(&self, buf: &'a [u8]) -> Result<LabelSections<'a>, String> {
        let (k, a) = (self.count, self.action_dim);
        let need = self.need(buf.len())?;
        let words: &[u32] =
            bytemuck::try_cast_slice(&buf[..need]).map_err(|e| format!("label message: {e}"))?;
        let (idx, rest) = words.split_at(k);
        let (mu, sigma) = rest.split_at(k * a);
        Ok((idx, bytemuck::cast_slice(mu), bytemuck::cast_slice(sigma)))
    }
}

/// A process's role in the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Role {
    /// `pedigree sim`.
    Sim = 0,
    /// `pedigree expert`.
    Expert = 1,
    /// `pedigree learn`.
    Learner = 2,
    /// `pedigree launch`.
    Launcher = 3,
}

impl Role {
    /// Parses the record field.
    pub fn from_u32(v: u32) -> Option<Role> {
        Some(match v {
            0 => Role::Sim,
            1 => Role::Expert,
            2 => Role::Learner,
            3 => Role::Launcher,
            _ => return None,
        })
    }

    /// Lower-case name (file names, tables).
    pub fn name(self) -> &'static str {
        match self {
            Role::Sim => "sim",
            Role::Expert => "expert",
            Role::Learner => "learner",
            Role::Launcher => "launcher",
        }
    }

    /// The role-specific counters of [`MetricsRecord::counters`], in order:
    /// the one list their CSV columns, `pedigree top` and the Prometheus
    /// endpoint all read.
    pub fn counters(self) -> &'static [CounterSpec] {
        match self {
            Role::Sim => SIM_COUNTERS,
            Role::Expert => EXPERT_COUNTERS,
            Role::Learner => LEARNER_COUNTERS,
            Role::Launcher => LAUNCHER_COUNTERS,
        }
    }
}

const SIM_COUNTERS: &[CounterSpec] = &[
    CounterSpec::gauge("envs", "pedigree_sim_envs", "Envs this sim actor steps."),
    CounterSpec::total("resets", "pedigree_sim_resets_total", "Episodes reset."),
    CounterSpec::total(
        "nan_resets",
        "pedigree_sim_nan_resets_total",
        "Episodes reset after a non-finite physics state.",
    ),
    CounterSpec::total("fetches", "pedigree_sim_fetches_total", "Treats fetched."),
    CounterSpec::gauge(
        "mean_d",
        "pedigree_sim_mean_distance_meters",
        "Mean curriculum distance of this actor's envs, m.",
    ),
    CounterSpec::total(
        "seq",
        "pedigree_sim_batches_total",
        "Batches sent to the learner.",
    ),
];

const EXPERT_COUNTERS: &[CounterSpec] = &[
    CounterSpec::total(
        "labels_served",
        "pedigree_expert_labels_total",
        "Envs labelled.",
    ),
    CounterSpec::total(
        "batches_seen",
        "pedigree_expert_batches_seen_total",
        "Obs batches read.",
    ),
    CounterSpec::gauge(
        "label_ms",
        "pedigree_expert_label_seconds",
        "Time to label the last batch, s.",
    )
    .scaled(1e-3),
];

const LEARNER_COUNTERS: &[CounterSpec] = &[
    CounterSpec::gauge(
        "iteration",
        "pedigree_learner_iteration",
        "Iterations done.",
    ),
    CounterSpec::gauge(
        "envs",
        "pedigree_learner_envs",
        "Envs in the last iteration.",
    ),
    CounterSpec::gauge(
        "actors",
        "pedigree_learner_actors",
        "Sim actors (lanes) joined.",
    ),
    CounterSpec::gauge(
        "bc_weight",
        "pedigree_learner_bc_weight",
        "The BC weight w_i.",
    ),
    CounterSpec::gauge(
        "lr",
        "pedigree_learner_learning_rate",
        "Learning rate in force.",
    ),
    CounterSpec::gauge(
        "loss_surrogate",
        "pedigree_learner_loss_surrogate",
        "PPO's clipped surrogate loss.",
    ),
    CounterSpec::gauge(
        "loss_bc_mu",
        "pedigree_learner_loss_bc_mu",
        "BC loss on the parents' means.",
    ),
    CounterSpec::gauge("loss_value", "pedigree_learner_loss_value", "Value loss."),
];

const LAUNCHER_COUNTERS: &[CounterSpec] = &[
    CounterSpec::gauge(
        "children",
        "pedigree_launcher_children",
        "Child processes alive.",
    ),
    CounterSpec::total(
        "restarts",
        "pedigree_launcher_restarts_total",
        "Restarts of crashed sim and expert actors.",
    ),
];

/// One role-specific counter of a [`MetricsRecord`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CounterSpec {
    /// Its column in `metrics/<role>-<id>.csv` and its name in `pedigree top`.
    pub name: &'static str,
    /// Its Prometheus name (units in the name, `_total` for a count).
    pub metric: &'static str,
    /// A count that only grows (a Prometheus counter), else a gauge.
    pub total: bool,
    /// What the record's value is multiplied by for `metric` (ms → s).
    pub scale: f64,
    /// Its Prometheus `# HELP` text.
    pub help: &'static str,
}

impl CounterSpec {
    const fn gauge(name: &'static str, metric: &'static str, help: &'static str) -> CounterSpec {
        CounterSpec {
            name,
            metric,
            total: false,
            scale: 1.0,
            help,
        }
    }

    const fn total(name: &'static str, metric: &'static str, help: &'static str) -> CounterSpec {
        CounterSpec {
            total: true,
            ..CounterSpec::gauge(name, metric, help)
        }
    }

    const fn scaled(self, scale: f64) -> CounterSpec {
        CounterSpec { scale, ..self }
    }
}

/// Counters per record.
pub const METRIC_COUNTERS: usize = 8;

/// One process's metrics of the last second, published once a second.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("pedigree::MetricsRecord")]
pub struct MetricsRecord {
    /// [`IPC_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// A [`Role`].
    pub role: u32,
    /// Actor id within the role.
    pub id: u32,
    /// Process id.
    pub pid: u32,
    /// Wall-clock time, ms since the Unix epoch.
    pub unix_ms: u64,
    /// Env steps (sim), labels (expert) or env steps served (learner) per s.
    pub steps_per_s: f64,
    /// Batch round trip p50, µs (sim: publish → actions, less the learner's
    /// service time; learner: receive → send).
    pub rtt_p50_us: f64,
    /// Batch round trip p99, µs.
    pub rtt_p99_us: f64,
    /// Fraction of the second spent working.
    pub work_frac: f64,
    /// Fraction spent waiting.
    pub wait_frac: f64,
    /// CPU use, % of one core.
    pub cpu_pct: f64,
    /// Resident memory, MiB.
    pub rss_mib: f64,
    /// Role-specific counters, named by [`Role::counters`].
    pub counters: [f64; METRIC_COUNTERS],
}

/// An obs batch as its receiver reads it: the header checked, the payload
/// split by the header's sizes.
#[derive(Debug)]
pub enum BatchMessage<'a> {
    /// A sim actor asks to join with `envs` envs.
    Hello {
        /// Envs it says it brings (unchecked: the roster refuses 0 or
        /// over [`MAX_ENVS_PER_ACTOR`] with a reply).
        envs: usize,
    },
    /// The actor leaves.
    Bye,
    /// A step's results and the observations to act on.
    Step(BatchSections<'a>),
    /// Fresh episodes' observations.
    Fresh(BatchSections<'a>),
}

/// Reads an obs batch that another process wrote (header and payload come
/// from shared memory and are trusted for nothing): the layout version, the
/// kind, the observation size (`obs_dim`, the receiver's), the env count and
/// the payload's length are checked; the layout hash is left to the caller,
/// which decides what a stranger's hash means.
pub fn read_batch<'a>(
    h: &BatchHeader,
    payload: &'a [u8],
    obs_dim: usize,
) -> Result<BatchMessage<'a>, String> {
    check_layout_version("obs batch", h.layout_version)?;
    let kind =
        BatchKind::from_u32(h.kind).ok_or_else(|| format!("unknown batch kind {}", h.kind))?;
    if h.obs_dim as usize != obs_dim {
        return Err(format!(
            "obs batch of {} obs per env, the job's layout has {obs_dim}",
            h.obs_dim
        ));
    }
    let envs = h.envs as usize;
    let sections = || {
        if envs > MAX_ENVS_PER_ACTOR {
            return Err(format!(
                "obs batch of {envs} envs, at most {MAX_ENVS_PER_ACTOR} per actor"
            ));
        }
        let sec = BatchLayout { envs, obs_dim }.split(payload)?;
        // Every consumer may then name a cause without a check of its own.
        if let Some((i, why)) = sec
            .ended
            .iter()
            .enumerate()
            .find_map(|(i, &c)| EpisodeEnd::from_wire_code(c).err().map(|e| (i, e)))
        {
            return Err(format!("obs batch, env {i}: {why}"));
        }
        Ok(sec)
    };
    Ok(match kind {
        // The roster answers a hello of a size it refuses, so it is read.
        BatchKind::Hello => BatchMessage::Hello { envs },
        BatchKind::Bye => BatchMessage::Bye,
        BatchKind::Step => BatchMessage::Step(sections()?),
        BatchKind::Fresh => BatchMessage::Fresh(sections()?),
    })
}

/// An action message as a sim actor reads it.
#[derive(Debug, PartialEq)]
pub enum ActionMessage<'a> {
    /// Step with these `[B·A]` actions; they answer batch `seq`.
    Act {
        /// The batch answered.
        seq: u64,
        /// The actions, env-major.
        actions: &'a [f32],
    },
    /// Restart every episode with `epoch`, at these curricula when the
    /// learner hands a predecessor's (or a checkpoint's) on.
    Restart {
        /// The restart epoch.
        epoch: u64,
        /// Each env's curriculum distance and terrain level, or none.
        curricula: Option<ActorCurricula>,
    },
    /// Leave the job.
    Stop,
    /// The learner refused this actor.
    Refuse,
}

/// What outlives an env's episodes and travels with a restart: the treat
/// curriculum's distance and the terrain level, one of each per env.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActorCurricula {
    /// Curriculum distance `d` per env, m.
    pub distance: Vec<f32>,
    /// Terrain level per env (`task.terrain_levels`; 0 when off).
    pub level: Vec<u32>,
}

impl ActorCurricula {
    /// `envs` envs at distance 0 on level 0 (before a first batch).
    pub fn zeros(envs: usize) -> ActorCurricula {
        ActorCurricula {
            distance: vec![0.0; envs],
            level: vec![0; envs],
        }
    }

    /// The number of envs the sections hold.
    pub fn len(&self) -> usize {
        self.distance.len()
    }

    /// Whether there are no envs.
    pub fn is_empty(&self) -> bool {
        self.distance.is_empty()
    }

    /// Copies a batch's distance and level sections.
    pub fn copy_from(&mut self, sec: &BatchSections<'_>) {
        self.distance.copy_from_slice(sec.distance);
        self.level.copy_from_slice(sec.level);
    }

    /// The `Restart` payload: distances, then levels (exact in f32 up to
    /// 2^24).
    pub fn to_wire(&self) -> Vec<f32> {
        let levels = self.level.iter().map(|&l| l as f32);
        self.distance.iter().copied().chain(levels).collect()
    }

    /// Reads [`ActorCurricula::to_wire`]: every distance finite and not
    /// negative, every level a whole number.
    pub fn from_wire(payload: &[f32]) -> Result<ActorCurricula, String> {
        let (distance, level) = payload.split_at(payload.len() / 2);
        if let Some(d) = distance.iter().find(|d| !d.is_finite() || **d < 0.0) {
            return Err(format!("curriculum distance {d} in a restart"));
        }
        let level = level
            .iter()
            .map(|&l| {
                if l.is_finite() && l >= 0.0 && l.fract() == 0.0 && l < 16_777_216.0 {
                    Ok(l as u32)
                } else {
                    Err(format!("terrain level {l} in a restart"))
                }
            })
            .collect::<Result<_, _>>()?;
        Ok(ActorCurricula {
            distance: distance.to_vec(),
            level,
        })
    }
}

/// Reads an action message for an actor of `envs` envs × `action_dim`
/// actions: the layout version, the kind and the payload's length are
/// checked.
pub fn read_actions<'a>(
    h: &ActionHeader,
    payload: &'a [f32],
    envs: usize,
    action_dim: usize,
) -> Result<ActionMessage<'a>, String> {
    check_layout_version("action message", h.layout_version)?;
    let kind =
        ActionKind::from_u32(h.kind).ok_or_else(|| format!("unknown action kind {}", h.kind))?;
    Ok(match kind {
        ActionKind::Act => {
            let want = envs.checked_mul(action_dim);
            if want != Some(payload.len()) {
                return Err(format!(
                    "{} actions for {envs} envs × {action_dim}",
                    payload.len()
                ));
            }
            ActionMessage::Act {
                seq: h.seq,
                actions: payload,
            }
        }
        ActionKind::Restart => {
            let curricula = match payload.len() {
                0 => None,
                n if Some(n) == envs.checked_mul(2) => Some(ActorCurricula::from_wire(payload)?),
                n => {
                    return Err(format!(
                        "{n} curriculum values for {envs} envs (a distance and a level each)"
                    ))
                }
            };
            ActionMessage::Restart {
                epoch: h.epoch,
                curricula,
            }
        }
        ActionKind::Stop => ActionMessage::Stop,
        ActionKind::Refuse => ActionMessage::Refuse,
    })
}

/// Reads a label message for a job of `action_dim` actions: the layout
/// version, the sizes and the payload's length are checked, and every σ_E
/// must be positive and every μ_E and σ_E finite (a label the BC loss
/// could not use).
pub fn read_labels<'a>(
    h: &LabelHeader,
    payload: &'a [u8],
    action_dim: usize,
) -> Result<LabelSections<'a>, String> {
    check_layout_version("label message", h.layout_version)?;
    if h.action_dim as usize != action_dim {
        return Err(format!(
            "labels of {} actions, the job's layout has {action_dim}",
            h.action_dim
        ));
    }
    let count = h.count as usize;
    if count > MAX_ENVS_PER_ACTOR {
        return Err(format!(
            "{count} labels, at most {MAX_ENVS_PER_ACTOR} per batch"
        ));
    }
    let (rows, mu, sigma) = LabelLayout { count, action_dim }.split(payload)?;
    if let Some(m) = mu.iter().find(|m| !m.is_finite()) {
        return Err(format!("a label's μ_E is {m}"));
    }
    if let Some(s) = sigma.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
        return Err(format!("a label's σ_E is {s}"));
    }
    Ok((rows, mu, sigma))
}

/// A message of another layout version is an error naming both.
fn check_layout_version(what: &str, version: u32) -> Result<(), String> {
    if version != IPC_LAYOUT_VERSION {
        return Err(format!(
            "{what}: IPC layout version {version}, this build speaks {IPC_LAYOUT_VERSION}"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batch_sections_round_trip_through_bytes() {
        let layout = BatchLayout {
            envs: 3,
            obs_dim: 2,
        };
        let mut buf = vec![0u32; layout.bytes().div_ceil(4)];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut buf);
        let s = layout.split_mut(bytes).unwrap();
        s.obs.copy_from_slice(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        s.reward.copy_from_slice(&[0.5, -0.5, 1.5]);
        s.distance.copy_from_slice(&[1.0, 1.5, 2.0]);
        s.terrain.copy_from_slice(&[0, 2, 1]);
        s.level.copy_from_slice(&[3, 0, 9]);
        s.truncated.copy_from_slice(&[0, 1, 0]);
        s.ended
            .copy_from_slice(&[0, EpisodeEnd::TimeLimit.wire_code(), 0]);
        let r = layout.split(bytes).unwrap();
        assert_eq!(r.obs[5], 6.0);
        assert_eq!(r.reward, [0.5, -0.5, 1.5]);
        assert_eq!(r.terrain, [0, 2, 1]);
        let mut carried = ActorCurricula::zeros(3);
        carried.copy_from(&r);
        assert_eq!(carried.distance, [1.0, 1.5, 2.0]);
        assert_eq!(carried.level, [3, 0, 9]);
        assert_eq!(r.truncated, [0, 1, 0]);
        assert_eq!(r.ended, [0, 1, 0]);
        assert!(layout.split(&bytes[..layout.bytes() - 1]).is_err());
        // Sizes from a corrupt header are an error, not an overflow.
        let huge = BatchLayout {
            envs: usize::MAX / 2,
            obs_dim: 3,
        };
        assert!(huge.split(bytes).is_err_and(|e| e.contains("overflows")));
        let labels = LabelLayout {
            count: usize::MAX / 4,
            action_dim: 12,
        };
        assert!(labels.split(bytes).is_err_and(|e| e.contains("overflows")));
    }

    fn batch_header(kind: BatchKind, envs: u32, obs_dim: u32) -> BatchHeader {
        BatchHeader {
            layout_version: IPC_LAYOUT_VERSION,
            kind: kind as u32,
            envs,
            obs_dim,
            ..Default::default()
        }
    }

    #[test]
    fn a_batch_is_read_only_when_its_header_and_payload_agree() {
        let layout = BatchLayout {
            envs: 2,
            obs_dim: 3,
        };
        let words = vec![0u32; layout.bytes().div_ceil(4)];
        let bytes: &[u8] = bytemuck::cast_slice(&words);
        let step = batch_header(BatchKind::Step, 2, 3);
        let Ok(BatchMessage::Step(sec)) = read_batch(&step, bytes, 3) else {
            panic!("a well-formed step is read");
        };
        assert_eq!((sec.obs.len(), sec.terrain.len()), (6, 2));
        let err = |h: &BatchHeader, p: &[u8], d| read_batch(h, p, d).unwrap_err();
        assert!(err(&step, &bytes[..bytes.len() - 4], 3).contains("expected for 2 envs"));
        assert!(err(&step, bytes, 4).contains("3 obs per env, the job's layout has 4"));
        let old = BatchHeader {
            layout_version: IPC_LAYOUT_VERSION + 1,
            ..step
        };
        assert!(err(&old, bytes, 3).contains("IPC layout version"));
        let odd = BatchHeader { kind: 9, ..step };
        assert!(err(&odd, bytes, 3).contains("unknown batch kind 9"));
        // An end code that names no cause.
        let mut odd_end = words.clone();
        let bytes_mut: &mut [u8] = bytemuck::cast_slice_mut(&mut odd_end);
        layout.split_mut(bytes_mut).unwrap().ended[1] = 99;
        let odd_end: &[u8] = bytemuck::cast_slice(&odd_end);
        assert!(err(&step, odd_end, 3).contains("env 1: episode end code 99"));
        let many = batch_header(BatchKind::Fresh, u32::MAX, 3);
        assert!(err(&many, bytes, 3).contains("at most 65536"));
        // Hellos and goodbyes carry no payload; a hello's size is the roster's.
        let hello = batch_header(BatchKind::Hello, 0, 3);
        assert!(matches!(
            read_batch(&hello, &[], 3),
            Ok(BatchMessage::Hello { envs: 0 })
        ));
        let bye = batch_header(BatchKind::Bye, 2, 3);
        assert!(matches!(read_batch(&bye, &[], 3), Ok(BatchMessage::Bye)));
    }

    #[test]
    fn actions_and_restarts_must_fit_the_actor() {
        let act = ActionHeader {
            layout_version: IPC_LAYOUT_VERSION,
            kind: ActionKind::Act as u32,
            seq: 7,
            ..Default::default()
        };
        let six = [0.5f32; 6];
        assert_eq!(
            read_actions(&act, &six, 2, 3),
            Ok(ActionMessage::Act {
                seq: 7,
                actions: &six
            })
        );
        assert_eq!(
            read_actions(&act, &six[..5], 2, 3),
            Err("5 actions for 2 envs × 3".into())
        );
        assert!(read_actions(&act, &six, usize::MAX, 3).is_err());
        let restart = ActionHeader {
            kind: ActionKind::Restart as u32,
            epoch: 4,
            ..act
        };
        assert_eq!(
            read_actions(&restart, &[], 2, 3),
            Ok(ActionMessage::Restart {
                epoch: 4,
                curricula: None
            })
        );
        let carried = ActorCurricula {
            distance: vec![1.5, 8.0],
            level: vec![0, 7],
        };
        let wire = carried.to_wire();
        assert_eq!(
            read_actions(&restart, &wire, 2, 3),
            Ok(ActionMessage::Restart {
                epoch: 4,
                curricula: Some(carried)
            })
        );
        assert!(read_actions(&restart, &six[..3], 2, 3)
            .is_err_and(|e| e.contains("3 curriculum values for 2 envs")));
        // A level that is no whole number, or a distance the curriculum
        // cannot have, is refused, naming it.
        assert!(read_actions(&restart, &[1.5, 8.0, 0.0, 2.5], 2, 3)
            .is_err_and(|e| e.contains("terrain level 2.5")));
        assert!(read_actions(&restart, &[1.5, f32::NAN, 0.0, 2.0], 2, 3)
            .is_err_and(|e| e.contains("curriculum distance NaN")));
        let odd = ActionHeader { kind: 8, ..act };
        assert!(read_actions(&odd, &[], 2, 3).is_err_and(|e| e.contains("unknown action kind 8")));
    }

    #[test]
    fn labels_must_fit_the_job_and_be_usable() {
        let layout = LabelLayout {
            count: 2,
            action_dim: 3,
        };
        let mut words = vec![0u32; layout.bytes() / 4];
        let (rows, mu, sigma) = layout
            .split_mut(bytemuck::cast_slice_mut(&mut words))
            .unwrap();
        rows.copy_from_slice(&[0, 5]);
        mu.fill(0.1);
        sigma.fill(0.5);
        let h = LabelHeader {
            layout_version: IPC_LAYOUT_VERSION,
            count: 2,
            action_dim: 3,
            ..Default::default()
        };
        let (rows, mu, _) = read_labels(&h, bytemuck::cast_slice(&words), 3).unwrap();
        assert_eq!((rows, mu.len()), (&[0, 5][..], 6));
        assert!(read_labels(&h, bytemuck::cast_slice(&words), 4)
            .is_err_and(|e| e.contains("labels of 3 actions")));
        let short: &[u8] = bytemuck::cast_slice(&words[..words.len() - 1]);
        assert!(read_labels(&h, short, 3).is_err());
        // σ_E of 0 or NaN is refused: the BC loss divides by it.
        let last = words.len() - 1;
        words[last] = 0f32.to_bits();
        assert!(
            read_labels(&h, bytemuck::cast_slice(&words), 3).is_err_and(|e| e.contains("σ_E is 0"))
        );
        words[last] = f32::NAN.to_bits();
        assert!(read_labels(&h, bytemuck::cast_slice(&words), 3).is_err());
        let many = LabelHeader {
            count: u32::MAX,
            ..h
        };
        assert!(read_labels(&many, &[], 3).is_err_and(|e| e.contains("at most 65536")));
    }

    #[test]
    fn every_role_s_counters_fit_the_record_and_follow_prometheus_naming() {
        for role in [Role::Sim, Role::Expert, Role::Learner, Role::Launcher] {
            let c = role.counters();
            assert!(c.len() <= METRIC_COUNTERS, "{role:?}");
            for (i, a) in c.iter().enumerate() {
                assert!(c[i + 1..]
                    .iter()
                    .all(|b| b.name != a.name && b.metric != a.metric));
                assert!(
                    a.metric.starts_with(&format!("pedigree_{}_", role.name())),
                    "{a:?}"
                );
                assert!(
                    a.metric
                        .chars()
                        .all(|ch| ch.is_ascii_lowercase() || ch.is_ascii_digit() || ch == '_'),
                    "{a:?}"
                );
                assert_eq!(a.total, a.metric.ends_with("_total"), "{a:?}");
                assert!(!a.help.is_empty() && a.scale > 0.0);
            }
        }
    }
}
