//! The obs batch: what every sim actor publishes on `obs`.

use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use super::{check_layout_version, IpcError};
use crate::episode::EpisodeEnd;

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
    /// The answer to [`crate::ipc::ActionKind::Save`]: the state file is
    /// written ([`BatchHeader::flags`] holds [`FLAG_SAVE_FAILED`] where it
    /// could not be); no payload sections are meaningful.
    Saved = 4,
}

/// [`BatchHeader::flags`] of a [`BatchKind::Fresh`] batch: its episodes go
/// on from a saved state ([`crate::ipc::ActionKind::Load`]) rather than
/// starting afresh.
pub const FLAG_CONTINUED: u32 = 1;
/// [`BatchHeader::flags`] of a [`BatchKind::Saved`] batch: the state could
/// not be written (the actor's log says why).
pub const FLAG_SAVE_FAILED: u32 = 2;

impl BatchKind {
    /// Parses the header field.
    pub fn from_u32(v: u32) -> Option<BatchKind> {
        Some(match v {
            0 => BatchKind::Hello,
            1 => BatchKind::Step,
            2 => BatchKind::Fresh,
            3 => BatchKind::Bye,
            4 => BatchKind::Saved,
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
    /// [`FLAG_CONTINUED`], [`FLAG_SAVE_FAILED`] or 0.
    pub flags: u32,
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
    fn need(&self, got: usize) -> Result<usize, IpcError> {
        let (b, d) = (self.envs, self.obs_dim);
        match self.checked_bytes() {
            Some(n) if got >= n => Ok(n),
            Some(n) => Err(IpcError::Size(format!(
                "obs batch of {got} bytes, {n} expected for {b} envs × {d} obs"
            ))),
            None => Err(IpcError::Size(format!(
                "obs batch of {b} envs × {d} obs overflows"
            ))),
        }
    }

    /// Splits a payload of [`BatchLayout::bytes`] bytes (4-aligned).
    pub fn split_mut<'a>(&self, buf: &'a mut [u8]) -> Result<BatchSectionsMut<'a>, IpcError> {
        let (b, d) = (self.envs, self.obs_dim);
        self.need(buf.len())?;
        let (words, flags) = buf.split_at_mut(4 * (b * d + 4 * b));
        let words: &mut [u32] = bytemuck::try_cast_slice_mut(words)
            .map_err(|e| IpcError::Size(format!("obs batch: {e}")))?;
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
    pub fn split<'a>(&self, buf: &'a [u8]) -> Result<BatchSections<'a>, IpcError> {
        let (b, d) = (self.envs, self.obs_dim);
        self.need(buf.len())?;
        let (words, flags) = buf.split_at(4 * (b * d + 4 * b));
        let words: &[u32] = bytemuck::try_cast_slice(words)
            .map_err(|e| IpcError::Size(format!("obs batch: {e}")))?;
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
    /// Fresh episodes' observations, or those of episodes that go on from
    /// a saved state (`continued`).
    Fresh {
        /// The observations and curricula.
        sections: BatchSections<'a>,
        /// The episodes go on from the saved state ([`FLAG_CONTINUED`]).
        continued: bool,
    },
    /// The actor saved its state as asked (`written`) or could not.
    Saved {
        /// The file is written.
        written: bool,
    },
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
) -> Result<BatchMessage<'a>, IpcError> {
    check_layout_version("obs batch", h.layout_version)?;
    let kind = BatchKind::from_u32(h.kind).ok_or(IpcError::UnknownKind {
        what: "batch",
        kind: h.kind,
    })?;
    if h.obs_dim as usize != obs_dim {
        return Err(IpcError::Size(format!(
            "obs batch of {} obs per env, the job's layout has {obs_dim}",
            h.obs_dim
        )));
    }
    let envs = h.envs as usize;
    let sections = || {
        if envs > MAX_ENVS_PER_ACTOR {
            return Err(IpcError::Size(format!(
                "obs batch of {envs} envs, at most {MAX_ENVS_PER_ACTOR} per actor"
            )));
        }
        let sec = BatchLayout { envs, obs_dim }.split(payload)?;
        // Every consumer may then name a cause without a check of its own.
        if let Some((i, why)) = sec
            .ended
            .iter()
            .enumerate()
            .find_map(|(i, &c)| EpisodeEnd::from_wire_code(c).err().map(|e| (i, e)))
        {
            return Err(IpcError::Value(format!("obs batch, env {i}: {why}")));
        }
        Ok(sec)
    };
    Ok(match kind {
        // The roster answers a hello of a size it refuses, so it is read.
        BatchKind::Hello => BatchMessage::Hello { envs },
        BatchKind::Bye => BatchMessage::Bye,
        BatchKind::Step => BatchMessage::Step(sections()?),
        BatchKind::Fresh => BatchMessage::Fresh {
            sections: sections()?,
            continued: h.flags & FLAG_CONTINUED != 0,
        },
        BatchKind::Saved => BatchMessage::Saved {
            written: h.flags & FLAG_SAVE_FAILED == 0,
        },
    })
}
