//! What the manager asks of a worker: a job's spec (train a species, or
//! score species on terrains), the worker's progress on it and the scores
//! it brings back.

use pedigree_proto::{ScoreInterval, TerrainGenome};
use serde::{Deserialize, Serialize};

use crate::config::{AlongConfig, LearnerDevice};
use crate::ids::{JobId, SpeciesId, TerrainId};

/// A terrain of the pool as jobs see it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TerrainRef {
    /// Its id in the store.
    pub id: TerrainId,
    /// Its genome.
    pub genome: TerrainGenome,
}

/// A species a job needs: its id, name and checkpoint blob.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeciesRef {
    /// Its id in the store.
    pub id: SpeciesId,
    /// Its name (`s<id>`).
    pub name: String,
    /// sha256 of its checkpoint bundle.
    pub blob: String,
}

/// A parent of a child job and the training terrains it relabels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParentRef {
    /// The parent.
    pub species: SpeciesRef,
    /// Indices into the job's `terrains`.
    pub terrains: Vec<usize>,
}

/// Train one species (a gen-0 specialist or a child), then evaluate it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSpec {
    /// The new species' name (the job folder and run name).
    pub name: String,
    /// Its generation.
    pub generation: u32,
    /// Training terrains (its niche).
    pub terrains: Vec<TerrainRef>,
    /// Parents (empty for a specialist).
    pub parents: Vec<ParentRef>,
    /// The whole job file as TOML (schedule included: bincode cannot carry
    /// serde's tagged enums), with each expert's `checkpoint` set to its
    /// parent's blob sha, which the worker replaces by the unpacked path.
    pub job_toml: String,
    /// Where its learner runs (a `cuda` job goes only to a worker with a
    /// CUDA device).
    pub learner_device: LearnerDevice,
}

/// Score some species on some terrains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSpec {
    /// Who to score (a train job's own product is scored without being listed).
    pub species: Vec<SpeciesRef>,
    /// On what.
    pub terrains: Vec<TerrainRef>,
    /// Ladder rungs (from the curriculum's d_min to `max_distance`).
    pub rungs: usize,
    /// Envs (one episode each) per rung.
    pub envs_per_rung: usize,
    /// The longest treat distance scored, m.
    pub max_distance: f32,
    /// The env config (everything but terrains and env count), as TOML.
    pub env_toml: String,
    /// Seed of the evaluation envs.
    pub seed: u64,
    /// Score sampled actions only, instead of the policy mean and samples.
    pub stochastic: bool,
    /// A train job's checkpoints scored along the way (off for an
    /// evaluate job).
    #[serde(default)]
    pub along: AlongConfig,
}

/// The scores of one checkpoint along a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlongPoint {
    /// Learner iterations done at the checkpoint.
    pub iteration: u64,
    /// Env steps consumed by then.
    pub env_steps: u64,
    /// d\* with its interval on each training terrain (the headline's
    /// actions, the smaller ladder of `evaluation.along`).
    pub scores: Vec<(TerrainId, ScoreInterval)>,
}

/// What a job does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum JobSpec {
    /// Train a species, then score it with `eval`.
    Train {
        /// What to train.
        train: TrainSpec,
        /// How to score the product (its `species` is empty).
        eval: EvalSpec,
    },
    /// Score species on terrains (new terrains, or candidate mutants for
    /// the minimal criterion).
    Evaluate(EvalSpec),
}

impl JobSpec {
    /// `specialist`, `child` or `evaluate`.
    pub fn kind(&self) -> &'static str {
        match self {
            JobSpec::Train { train, .. } if train.parents.is_empty() => "specialist",
            JobSpec::Train { .. } => "child",
            JobSpec::Evaluate(_) => "evaluate",
        }
    }

    /// True when only a worker with a CUDA device can run it.
    pub fn needs_gpu(&self) -> bool {
        matches!(self, JobSpec::Train { train, .. } if train.learner_device == LearnerDevice::Cuda)
    }

    /// Every blob a worker must fetch before starting.
    pub fn blobs(&self) -> Vec<String> {
        match self {
            JobSpec::Train { train, .. } => train
                .parents
                .iter()
                .map(|p| p.species.blob.clone())
                .collect(),
            JobSpec::Evaluate(e) => e.species.iter().map(|s| s.blob.clone()).collect(),
        }
    }
}

/// Worker → manager (put on `progress/<worker>`): still alive, this far.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// The worker's id, as in its claim.
    pub worker: String,
    /// Job id.
    pub job: JobId,
    /// Lease attempt.
    pub attempt: u32,
    /// The lease's key (see the runtime's `wire::Lease`); the store keeps
    /// progress without it.
    #[serde(default)]
    pub lease_key: u64,
    /// What the worker is doing.
    pub phase: Phase,
    /// Learner iterations done (train phase).
    pub iteration: u64,
    /// Iterations planned.
    pub iterations: u64,
    /// Env steps per second of the last iteration.
    pub steps_per_s: f64,
}

/// What a worker is doing with its job. On the wire and in the store it
/// is its name (`fetch`, `train`, `eval`, `upload`), as it was when the
/// phase was a free string, so old stores and messages read the same.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Phase {
    /// Fetching the job's inputs (parents' checkpoints).
    Fetch,
    /// Training.
    Train,
    /// Scoring checkpoints.
    Eval,
    /// Uploading the products.
    Upload,
}

impl Phase {
    /// Every phase, in the order a job goes through them.
    pub const ALL: [Phase; 4] = [Phase::Fetch, Phase::Train, Phase::Eval, Phase::Upload];

    /// The phase's name.
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::Fetch => "fetch",
            Phase::Train => "train",
            Phase::Eval => "eval",
            Phase::Upload => "upload",
        }
    }
}

impl std::fmt::Display for Phase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Phase {
    type Err = String;

    fn from_str(s: &str) -> Result<Phase, String> {
        Phase::ALL
            .into_iter()
            .find(|p| p.as_str() == s)
            .ok_or_else(|| format!("unknown phase {s:?} (fetch, train, eval or upload)"))
    }
}

impl Serialize for Phase {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for Phase {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Phase, D::Error> {
        let name = String::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

/// One score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// Species id ([`SpeciesId::PRODUCT`] for a train job's own product,
    /// not yet in the store).
    pub species: SpeciesId,
    /// Terrain id.
    pub terrain: TerrainId,
    /// d\*, the treat distance fetched with probability ½, with its 95%
    /// interval, metres (of the policy mean unless the evaluation scores
    /// sampled actions).
    pub score: ScoreInterval,
    /// d\* with sampled actions, when both were scored.
    pub sampled: Option<ScoreInterval>,
    /// Treats fetched per episode.
    pub treats_per_episode: f64,
    /// Episodes scored.
    pub episodes: u64,
}
