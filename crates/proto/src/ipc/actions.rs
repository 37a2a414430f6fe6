//! The action message: what the learner sends one sim actor.

use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use super::{check_layout_version, BatchSections, IpcError};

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
    /// Write the envs' whole state for the checkpoint of iteration `epoch`
    /// ([`crate::ipc::sim_state_file`]) and answer
    /// [`BatchKind::Saved`]; the episodes go on.
    Save = 4,
    /// Load the state saved for the checkpoint of iteration `epoch` and
    /// send a [`BatchKind::Fresh`] batch of the episodes that go on; where
    /// the state cannot be loaded, restart as [`ActionKind::Restart`] does
    /// (the payload is its curricula).
    Load = 5,
}

impl ActionKind {
    /// Parses the header field.
    pub fn from_u32(v: u32) -> Option<ActionKind> {
        Some(match v {
            0 => ActionKind::Act,
            1 => ActionKind::Restart,
            2 => ActionKind::Stop,
            3 => ActionKind::Refuse,
            4 => ActionKind::Save,
            5 => ActionKind::Load,
            _ => return None,
        })
    }
}

/// Header of an action message; the payload is `[B·A] f32` for
/// [`ActionKind::Act`], empty or `[2·B] f32` (curriculum distances, then
/// terrain levels) for [`ActionKind::Restart`] and [`ActionKind::Load`],
/// and empty otherwise.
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
    /// Restart epoch ([`ActionKind::Restart`]); the checkpoint's iteration
    /// ([`ActionKind::Save`], [`ActionKind::Load`]).
    pub epoch: u64,
    /// Time the learner spent between receiving the batch and sending
    /// these actions, ns: the sim subtracts it to get the transport's
    /// round trip.
    pub service_ns: u64,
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
    /// Save the envs' whole state for the checkpoint of `iteration`.
    Save {
        /// The checkpoint's iteration.
        iteration: u64,
    },
    /// Load the state saved for the checkpoint of `iteration`; where it
    /// cannot be, restart with epoch `iteration` at these curricula.
    Load {
        /// The checkpoint's iteration.
        iteration: u64,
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
    pub fn from_wire(payload: &[f32]) -> Result<ActorCurricula, IpcError> {
        let (distance, level) = payload.split_at(payload.len() / 2);
        if let Some(d) = distance.iter().find(|d| !d.is_finite() || **d < 0.0) {
            return Err(IpcError::Value(format!(
                "curriculum distance {d} in a restart"
            )));
        }
        let level = level
            .iter()
            .map(|&l| {
                if l.is_finite() && l >= 0.0 && l.fract() == 0.0 && l < 16_777_216.0 {
                    Ok(l as u32)
                } else {
                    Err(IpcError::Value(format!("terrain level {l} in a restart")))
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
) -> Result<ActionMessage<'a>, IpcError> {
    check_layout_version("action message", h.layout_version)?;
    let kind = ActionKind::from_u32(h.kind).ok_or(IpcError::UnknownKind {
        what: "action",
        kind: h.kind,
    })?;
    Ok(match kind {
        ActionKind::Act => {
            let want = envs.checked_mul(action_dim);
            if want != Some(payload.len()) {
                return Err(IpcError::Size(format!(
                    "{} actions for {envs} envs × {action_dim}",
                    payload.len()
                )));
            }
            ActionMessage::Act {
                seq: h.seq,
                actions: payload,
            }
        }
        ActionKind::Restart | ActionKind::Load => {
            let curricula = match payload.len() {
                0 => None,
                n if Some(n) == envs.checked_mul(2) => Some(ActorCurricula::from_wire(payload)?),
                n => {
                    return Err(IpcError::Size(format!(
                        "{n} curriculum values for {envs} envs (a distance and a level each)"
                    )))
                }
            };
            if kind == ActionKind::Load {
                ActionMessage::Load {
                    iteration: h.epoch,
                    curricula,
                }
            } else {
                ActionMessage::Restart {
                    epoch: h.epoch,
                    curricula,
                }
            }
        }
        ActionKind::Save => ActionMessage::Save { iteration: h.epoch },
        ActionKind::Stop => ActionMessage::Stop,
        ActionKind::Refuse => ActionMessage::Refuse,
    })
}
