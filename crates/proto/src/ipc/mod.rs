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

// Each file holds one message family: its header, its byte layout and
// the reader that checks what another process wrote. `Pod` proves at
// compile time that a header has no padding, so every byte of it in
// shared memory is a field.
mod actions;
mod batch;
mod error;
mod labels;
mod metrics;

pub use actions::{read_actions, ActionHeader, ActionKind, ActionMessage, ActorCurricula};
pub use batch::{
    read_batch, BatchHeader, BatchKind, BatchLayout, BatchMessage, BatchSections, BatchSectionsMut,
    FLAG_CONTINUED, FLAG_SAVE_FAILED, MAX_ENVS_PER_ACTOR,
};
pub use error::IpcError;
pub use labels::{read_labels, LabelHeader, LabelLayout, LabelSections, LabelSectionsMut};
pub use metrics::{
    CounterSpec, ExpertCounters, LauncherCounters, LearnerCounters, MetricsRecord, Role,
    SimCounters, METRIC_COUNTERS,
};

/// Version of every layout in this module; bumped on any change.
pub const IPC_LAYOUT_VERSION: u32 = 4;

/// The file in which sim actor `actor` keeps its envs' whole state for the
/// checkpoint of `iteration` ([`ActionKind::Save`]), in the job folder's
/// `checkpoints/`: the learner and the actor both name it so.
pub fn sim_state_file(iteration: u64, actor: u32) -> String {
    format!("ckpt_{iteration:06}.sim-{actor}")
}

/// `pedigree/<job>/<stream>`.
pub fn service_name(job: &str, stream: &str) -> String {
    format!("pedigree/{job}/{stream}")
}

/// The actions stream of one sim actor incarnation.
pub fn actions_stream(actor_id: u32, pid: u32) -> String {
    format!("actions/{actor_id}-{pid}")
}

/// A message of another layout version is an error naming both.
fn check_layout_version(what: &'static str, version: u32) -> Result<(), IpcError> {
    if version != IPC_LAYOUT_VERSION {
        return Err(IpcError::Version { what, got: version });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::EpisodeEnd;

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
        assert!(huge
            .split(bytes)
            .is_err_and(|e| e.to_string().contains("overflows")));
        let labels = LabelLayout {
            count: usize::MAX / 4,
            action_dim: 12,
        };
        assert!(labels
            .split(bytes)
            .is_err_and(|e| e.to_string().contains("overflows")));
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
        let err = |h: &BatchHeader, p: &[u8], d| read_batch(h, p, d).unwrap_err().to_string();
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
        // A save's answer carries no payload; its flag says how it went.
        let saved = batch_header(BatchKind::Saved, 2, 3);
        assert!(matches!(
            read_batch(&saved, &[], 3),
            Ok(BatchMessage::Saved { written: true })
        ));
        let failed = BatchHeader {
            flags: FLAG_SAVE_FAILED,
            ..saved
        };
        assert!(matches!(
            read_batch(&failed, &[], 3),
            Ok(BatchMessage::Saved { written: false })
        ));
        // A fresh batch says whether its episodes went on from a save.
        let fresh = batch_header(BatchKind::Fresh, 2, 3);
        let continued = BatchHeader {
            flags: FLAG_CONTINUED,
            ..fresh
        };
        for (h, want) in [(fresh, false), (continued, true)] {
            let Ok(BatchMessage::Fresh { continued, .. }) = read_batch(&h, bytes, 3) else {
                panic!("a well-formed fresh batch is read");
            };
            assert_eq!(continued, want);
        }
    }

    #[test]
    fn a_sim_state_file_is_named_by_checkpoint_and_actor() {
        assert_eq!(sim_state_file(40, 3), "ckpt_000040.sim-3");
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
            Err(IpcError::Size("5 actions for 2 envs × 3".into()))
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
            .is_err_and(|e| e.to_string().contains("3 curriculum values for 2 envs")));
        // A level that is no whole number, or a distance the curriculum
        // cannot have, is refused, naming it.
        assert!(read_actions(&restart, &[1.5, 8.0, 0.0, 2.5], 2, 3)
            .is_err_and(|e| e.to_string().contains("terrain level 2.5")));
        assert!(read_actions(&restart, &[1.5, f32::NAN, 0.0, 2.0], 2, 3)
            .is_err_and(|e| e.to_string().contains("curriculum distance NaN")));
        // A save names its checkpoint by the epoch field; a load carries
        // the curricula a restart would, for when the state does not load.
        let save = ActionHeader {
            kind: ActionKind::Save as u32,
            epoch: 40,
            ..act
        };
        assert_eq!(
            read_actions(&save, &[], 2, 3),
            Ok(ActionMessage::Save { iteration: 40 })
        );
        let load = ActionHeader {
            kind: ActionKind::Load as u32,
            ..save
        };
        assert_eq!(
            read_actions(&load, &wire, 2, 3),
            Ok(ActionMessage::Load {
                iteration: 40,
                curricula: Some(ActorCurricula {
                    distance: vec![1.5, 8.0],
                    level: vec![0, 7],
                })
            })
        );
        assert!(read_actions(&load, &six[..3], 2, 3).is_err());
        let odd = ActionHeader { kind: 8, ..act };
        assert!(read_actions(&odd, &[], 2, 3)
            .is_err_and(|e| e.to_string().contains("unknown action kind 8")));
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
            .is_err_and(|e| e.to_string().contains("labels of 3 actions")));
        let short: &[u8] = bytemuck::cast_slice(&words[..words.len() - 1]);
        assert!(read_labels(&h, short, 3).is_err());
        // σ_E of 0 or NaN is refused: the BC loss divides by it.
        let last = words.len() - 1;
        words[last] = 0f32.to_bits();
        assert!(read_labels(&h, bytemuck::cast_slice(&words), 3)
            .is_err_and(|e| e.to_string().contains("σ_E is 0")));
        words[last] = f32::NAN.to_bits();
        assert!(read_labels(&h, bytemuck::cast_slice(&words), 3).is_err());
        let many = LabelHeader {
            count: u32::MAX,
            ..h
        };
        assert!(read_labels(&many, &[], 3).is_err_and(|e| e.to_string().contains("at most 65536")));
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
