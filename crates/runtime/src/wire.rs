//! The control plane's messages: serde structs encoded with bincode 2, each
//! wrapped in an [`Envelope`] that carries the wire version. Decoding checks
//! the size before anything else, so a malformed or oversized message is a
//! counted [`WireError`], never a crash or an allocation bomb.

use pedigree_evo::job::{AlongPoint, JobSpec, Score};
use pedigree_evo::JobId;
use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// Bumped whenever a message's meaning or layout changes, or the key
/// expressions they travel on (7: a worker's token names its incarnation,
/// so a worker of 6 would go unseen by a manager of 7).
pub const WIRE_VERSION: u16 = 7;
/// Largest control message (claims, offers, progress, results).
pub const MAX_CONTROL_BYTES: usize = 4 << 20;
/// Largest blob message (a checkpoint bundle).
pub const MAX_BLOB_BYTES: usize = 256 << 20;

/// Why a message was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WireError {
    /// Over the size limit of its key.
    #[error("message of {size} bytes is over the {limit}-byte limit")]
    Oversized {
        /// Its size.
        size: usize,
        /// The limit.
        limit: usize,
    },
    /// Not a bincode encoding of the expected type.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// Encoded by another wire version.
    #[error("message is wire version {got}, this build speaks {WIRE_VERSION}")]
    Version {
        /// The sender's version.
        got: u16,
    },
}

#[derive(Serialize, Deserialize)]
struct Envelope<T> {
    version: u16,
    body: T,
}

/// The encoding of messages and blob bundles. The limit also bounds what
/// a length prefix may make a decoder allocate: without one, eight bytes
/// claiming an exabyte abort the process (found by `fuzz/`'s bundle target).
pub(crate) fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<{ MAX_BLOB_BYTES }>()
}

/// As [`bincode_config`], bounded by a control message's size.
fn control_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<{ MAX_CONTROL_BYTES }>()
}

/// Encodes `body` in a versioned envelope.
pub fn encode<T: Serialize>(body: &T) -> Vec<u8> {
    #[derive(Serialize)]
    struct EnvelopeRef<'a, T> {
        version: u16,
        body: &'a T,
    }
    bincode::serde::encode_to_vec(
        EnvelopeRef {
            version: WIRE_VERSION,
            body,
        },
        bincode_config(),
    )
    .expect("encoding to a Vec cannot fail")
}

/// Decodes a message of at most `limit` bytes; the version is checked
/// first so an old peer gets a clear error rather than garbage.
pub fn decode<T: DeserializeOwned>(bytes: &[u8], limit: usize) -> Result<T, WireError> {
    if bytes.len() > limit {
        return Err(WireError::Oversized {
            size: bytes.len(),
            limit,
        });
    }
    let (version, _): (u16, usize) = bincode::serde::decode_from_slice(bytes, bincode_config())
        .map_err(|e| WireError::Malformed(e.to_string()))?;
    if version != WIRE_VERSION {
        return Err(WireError::Version { got: version });
    }
    // A control message may not make the decoder allocate more than a
    // control message can hold.
    let decoded = if limit <= MAX_CONTROL_BYTES {
        bincode::serde::decode_from_slice(bytes, control_config())
    } else {
        bincode::serde::decode_from_slice(bytes, bincode_config())
    };
    let (env, used): (Envelope<T>, usize) =
        decoded.map_err(|e| WireError::Malformed(e.to_string()))?;
    if used != bytes.len() {
        return Err(WireError::Malformed(format!(
            "{} trailing bytes",
            bytes.len() - used
        )));
    }
    Ok(env.body)
}

/// Worker → manager (query `claim`): give me a job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClaimRequest {
    /// The worker's id (also its liveliness token's last chunk).
    pub worker: String,
    /// Its host name, for the status display.
    pub host: String,
    /// Its zenoh session's id (also its token's last chunk): the lease it
    /// gets is bound to this session, not to the id alone.
    pub session: String,
    /// What it has to run jobs on.
    pub resources: Resources,
}

/// What a worker declares it has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Resources {
    /// CPUs it may use (Slurm's allocation under Slurm, else the CPUs this
    /// process may run on).
    pub cpus: u32,
    /// CUDA devices libtorch sees.
    pub cuda_devices: u32,
}

impl std::fmt::Display for Resources {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} CPUs, {} CUDA devices", self.cpus, self.cuda_devices)
    }
}

/// A granted lease: the job, fenced by its attempt counter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lease {
    /// Job id.
    pub job: JobId,
    /// Attempt number (1-based); results must carry it.
    pub attempt: u32,
    /// Seconds without progress after which the lease expires.
    pub lease_s: f64,
    /// A random number only the claimant was told: progress and results
    /// must carry it, so nobody else can keep the lease alive or end it.
    pub key: u64,
}

/// Manager → worker: the answer to a claim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ClaimReply {
    /// Run this.
    Job {
        /// The lease.
        lease: Lease,
        /// The work.
        spec: Box<JobSpec>,
    },
    /// Nothing to hand out now: ask again after this many seconds.
    Wait {
        /// How long to wait before asking again, s.
        retry_s: f64,
    },
    /// The run is complete: exit.
    Done,
}

/// What a job produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Outcome {
    /// A trained species (its blob already uploaded) and its scores.
    Trained {
        /// sha256 of the uploaded checkpoint bundle.
        blob: String,
        /// Learner iterations done.
        iterations: u64,
        /// Env steps consumed.
        env_steps: u64,
        /// Wall-clock seconds of training.
        train_s: f64,
        /// Wall-clock seconds of scoring the product (and its checkpoints
        /// along the way): what `--dry-run` estimates evaluations from.
        eval_s: f64,
        /// sha256 of the uploaded training log (the learner's
        /// `metrics.csv`: the curves a sweep's report draws).
        log: Option<String>,
        /// Scores of the product.
        scores: Vec<Score>,
        /// Checkpoints scored along the way (`evaluation.along`).
        along: Vec<AlongPoint>,
    },
    /// Scores of an evaluate job.
    Evaluated {
        /// One per (species, terrain) the job asked for.
        scores: Vec<Score>,
    },
    /// The job failed on this worker.
    Failed {
        /// Why, for the job's record.
        reason: String,
    },
    /// The worker was told to stop: the job goes back to the queue without
    /// counting as a failed attempt.
    Abandoned {
        /// Why it was given back, for the run's log.
        reason: String,
    },
}

/// Worker → manager (query `report`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobReport {
    /// The reporting worker's id, as in its claim.
    pub worker: String,
    /// The lease it worked under.
    pub lease: Lease,
    /// The product.
    pub outcome: Outcome,
}

/// Manager → worker: what became of a report or an upload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Ack {
    /// Counted (or already counted: a duplicate of an accepted report).
    Accepted,
    /// Not counted, and why (stale lease, unknown job, bad blob…).
    Refused(String),
}

/// What an upload carries; the manager checks each kind's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum BlobKind {
    /// A checkpoint bundle ([`crate::blob::pack_checkpoint`]).
    Checkpoint,
    /// A learner's `metrics.csv`.
    TrainingLog,
}

/// Worker → manager (query `upload`): a checkpoint bundle or training log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Upload {
    /// What it is.
    pub kind: BlobKind,
    /// The sha256 the worker computed.
    pub sha256: String,
    /// The bundle.
    #[serde(with = "bytes_field")]
    pub bytes: Vec<u8>,
}

/// Manager → worker (query `blob/<sha>`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum BlobReply {
    /// The bytes (the worker verifies them again).
    Found(#[serde(with = "bytes_field")] Vec<u8>),
    /// Not there, or corrupt in the manager's store.
    Missing(String),
}

/// Bytes as one bincode byte string, not a sequence of varints (for
/// `#[serde(with = "…")]` on `Vec<u8>` fields; blob bundles use it too).
pub(crate) mod bytes_field {
    use serde::{Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(v)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Vec<u8>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("bytes")
            }
            fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
                Ok(v.to_vec())
            }
            fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
                Ok(v)
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Vec<u8>, A::Error> {
                let mut out = Vec::new();
                while let Some(b) = a.next_element()? {
                    out.push(b);
                }
                Ok(out)
            }
        }
        d.deserialize_byte_buf(V)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_round_trip() {
        let r = JobReport {
            worker: "w1".into(),
            lease: Lease {
                job: JobId(3),
                attempt: 2,
                lease_s: 60.0,
                key: u64::MAX - 7,
            },
            outcome: Outcome::Failed { reason: "x".into() },
        };
        let bytes = encode(&r);
        assert_eq!(decode::<JobReport>(&bytes, MAX_CONTROL_BYTES).unwrap(), r);
        let u = Upload {
            kind: BlobKind::TrainingLog,
            sha256: "ab".into(),
            bytes: vec![7; 1000],
        };
        let bytes = encode(&u);
        assert!(bytes.len() < 1100, "bytes are packed: {}", bytes.len());
        assert_eq!(decode::<Upload>(&bytes, MAX_BLOB_BYTES).unwrap(), u);
    }

    #[test]
    fn a_progress_phase_travels_as_its_name_as_the_free_string_did() {
        use pedigree_evo::job::{Phase, Progress};
        // The layout before `Phase` was an enum: the same fields, a string.
        #[derive(Serialize)]
        struct OldProgress {
            worker: String,
            job: JobId,
            attempt: u32,
            lease_key: u64,
            phase: String,
            iteration: u64,
            iterations: u64,
            steps_per_s: f64,
        }
        let old = |phase: &str| {
            encode(&OldProgress {
                worker: "w".into(),
                job: JobId(4),
                attempt: 1,
                lease_key: 9,
                phase: phase.into(),
                iteration: 3,
                iterations: 10,
                steps_per_s: 5.0,
            })
        };
        for phase in Phase::ALL {
            let p = decode::<Progress>(&old(phase.as_str()), MAX_CONTROL_BYTES).unwrap();
            assert_eq!(p.phase, phase);
            assert_eq!(encode(&p), old(phase.as_str()));
        }
        assert!(matches!(
            decode::<Progress>(&old("spoofed"), MAX_CONTROL_BYTES),
            Err(WireError::Malformed(e)) if e.contains("spoofed")
        ));
    }

    #[test]
    fn bad_messages_are_errors() {
        let bytes = encode(&ClaimRequest {
            worker: "w".into(),
            host: "h".into(),
            session: "s".into(),
            resources: Default::default(),
        });
        assert!(matches!(
            decode::<ClaimRequest>(&bytes, 3),
            Err(WireError::Oversized { .. })
        ));
        assert!(matches!(
            decode::<ClaimRequest>(&bytes[..bytes.len() - 1], MAX_CONTROL_BYTES),
            Err(WireError::Malformed(_))
        ));
        assert!(matches!(
            decode::<ClaimRequest>(&[0xff, 0xff, 0xff], MAX_CONTROL_BYTES),
            Err(WireError::Malformed(_))
        ));
        let mut other = encode(&ClaimRequest {
            worker: "w".into(),
            host: "h".into(),
            session: "s".into(),
            resources: Default::default(),
        });
        other[0] = 9;
        assert_eq!(
            decode::<ClaimRequest>(&other, MAX_CONTROL_BYTES),
            Err(WireError::Version { got: 9 })
        );
        // A huge claimed length must not allocate it.
        let mut huge = vec![1u8];
        huge.extend_from_slice(&[0xfd, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f]);
        assert!(decode::<ClaimRequest>(&huge, MAX_CONTROL_BYTES).is_err());
    }
}
