//! The evolution's records: terrains of the pool, species, the pedigree's
//! edges, evaluations and jobs, as the store holds them and the selection
//! policies read them.

use anyhow::{bail, Result};
use pedigree_proto::{BlendSchedule, BudgetConfig, ScoreInterval, TerrainGenome};
use serde::{Deserialize, Serialize};

use crate::ids::{JobId, SpeciesId, TerrainId};
use crate::job::{AlongPoint, JobSpec, Progress};

/// A terrain's place in the pool.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerrainStatus {
    /// In the pool: species are trained and scored on it.
    Active,
    /// Pushed out by `max_active`; kept for novelty.
    Archived,
    /// A proposed mutant waiting for its minimal-criterion evaluation.
    Candidate,
    /// A mutant that failed the minimal criterion or lost on novelty.
    Rejected,
}

impl TerrainStatus {
    /// Its name in the store.
    pub fn as_str(self) -> &'static str {
        match self {
            TerrainStatus::Active => "active",
            TerrainStatus::Archived => "archived",
            TerrainStatus::Candidate => "candidate",
            TerrainStatus::Rejected => "rejected",
        }
    }
    /// The inverse of `as_str`; an unknown name is an error naming it.
    pub fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "active" => TerrainStatus::Active,
            "archived" => TerrainStatus::Archived,
            "candidate" => TerrainStatus::Candidate,
            "rejected" => TerrainStatus::Rejected,
            _ => bail!("unknown terrain status `{s}`"),
        })
    }
}

/// A terrain row.
#[derive(Debug, Clone, PartialEq)]
pub struct Terrain {
    /// Its row id in the store.
    pub id: TerrainId,
    /// What the terrain is: kind, difficulty and seed.
    pub genome: TerrainGenome,
    /// The terrain it mutated from.
    pub parent: Option<TerrainId>,
    /// Pool status.
    pub status: TerrainStatus,
    /// Generation of the pedigree when it was created.
    pub generation: u32,
    /// Novelty at admission.
    pub novelty: Option<f64>,
    /// Admitted by the minimal criterion (counts for ANNECS).
    pub admitted: bool,
    /// Mutants of it have been proposed.
    pub mutated: bool,
    /// Creation time.
    pub created_at: f64,
}

/// Where a species came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The BC/RL blend it trained with (λ for `exp`).
    pub schedule: BlendSchedule,
    /// The job's budget.
    pub budget: BudgetConfig,
    /// Learner iterations done.
    pub iterations: u64,
    /// Env steps consumed.
    pub env_steps: u64,
    /// Training wall-clock seconds.
    pub train_s: f64,
    /// Wall-clock seconds of scoring it after training (0 when not
    /// recorded: imported, or stored before it was).
    #[serde(default)]
    pub eval_s: f64,
    /// The worker that trained it.
    pub worker: String,
    /// sha256 of its training log blob (`metrics.csv`), when uploaded.
    #[serde(default)]
    pub log: Option<String>,
    /// Checkpoints scored along the way (`evaluation.along`), oldest first.
    #[serde(default)]
    pub along: Vec<AlongPoint>,
}

/// What ended a species' training.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BudgetStop {
    /// Its budget's iterations, as planned.
    Iterations,
    /// Its budget's env steps, as planned.
    EnvSteps,
    /// The minutes cap, before the iterations or env steps: the science
    /// of this species depends on the machine's speed.
    Minutes,
    /// Brought in as a checkpoint, not trained by the run.
    Imported,
}

impl BudgetStop {
    /// As the reports print it.
    pub fn words(self) -> &'static str {
        match self {
            BudgetStop::Iterations => "iterations",
            BudgetStop::EnvSteps => "env steps",
            BudgetStop::Minutes => "**minutes cap**",
            BudgetStop::Imported => "imported",
        }
    }
}

impl Provenance {
    /// The worker name of a species brought in as a checkpoint.
    pub const IMPORTED: &'static str = "import";

    /// What ended its training: the planned iterations or env steps, or
    /// the minutes cap before either (the only other way a learner stops
    /// short of its budget).
    pub fn stopped_by(&self) -> BudgetStop {
        if self.worker == Self::IMPORTED {
            BudgetStop::Imported
        } else if self.iterations >= self.budget.iterations {
            BudgetStop::Iterations
        } else if self.budget.env_steps.is_some_and(|e| self.env_steps >= e) {
            BudgetStop::EnvSteps
        } else {
            BudgetStop::Minutes
        }
    }
}

/// A species row.
#[derive(Debug, Clone, PartialEq)]
pub struct Species {
    /// Its row id in the store (the `3` of `s3`).
    pub id: SpeciesId,
    /// Name (`s<id>`).
    pub name: String,
    /// Its generation: 0 for a specialist, one past its oldest parent's for a child.
    pub generation: u32,
    /// sha256 of its checkpoint bundle in `blobs/`.
    pub blob: String,
    /// Terrain ids it trained on.
    pub niche: Vec<TerrainId>,
    /// Training provenance.
    pub provenance: Provenance,
    /// The job that made it.
    pub job: JobId,
    /// Creation time.
    pub created_at: f64,
}

/// An edge row.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    /// Parent species.
    pub parent: SpeciesId,
    /// Child species.
    pub child: SpeciesId,
    /// The child's blend schedule.
    pub schedule: BlendSchedule,
    /// Terrain ids this parent relabelled.
    pub terrains: Vec<TerrainId>,
}

/// The score matrix: each (species, terrain) evaluation.
pub type ScoreMatrix = std::collections::HashMap<(SpeciesId, TerrainId), Evaluation>;

/// An evaluation row.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// The species scored.
    pub species: SpeciesId,
    /// The terrain it was scored on.
    pub terrain: TerrainId,
    /// d\*, metres: `interval.d_star`, what niches, mastery and the minimal
    /// criterion compare.
    pub score: f64,
    /// d\* with its 95% interval.
    pub interval: ScoreInterval,
    /// d\* with sampled actions, when scored.
    pub sampled: Option<ScoreInterval>,
    /// Treats per episode.
    pub treats_per_episode: f64,
    /// Episodes the score was measured from.
    pub episodes: u64,
}

impl Evaluation {
    /// A row from its headline interval.
    pub fn new(species: SpeciesId, terrain: TerrainId, interval: ScoreInterval) -> Evaluation {
        Evaluation {
            species,
            terrain,
            score: interval.d_star,
            interval,
            sampled: None,
            treats_per_episode: 0.0,
            episodes: 0,
        }
    }
}

/// A job's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobState {
    /// Waiting for a worker.
    Queued,
    /// Leased to a worker.
    Leased,
    /// Its result is in.
    Done,
    /// Failed `max_attempts` times.
    Failed,
}

impl JobState {
    /// Its name in the store.
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Leased => "leased",
            JobState::Done => "done",
            JobState::Failed => "failed",
        }
    }
    /// The inverse of `as_str`; an unknown name is an error naming it.
    pub fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "queued" => JobState::Queued,
            "leased" => JobState::Leased,
            "done" => JobState::Done,
            "failed" => JobState::Failed,
            _ => bail!("unknown job state `{s}`"),
        })
    }
}

/// A lease row.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaseRow {
    /// Attempt it fences.
    pub attempt: u32,
    /// The id of the worker that holds it.
    pub worker: String,
    /// The holder's zenoh session: the lease ends with it, not with
    /// another session under the same worker id.
    pub session: String,
    /// The key progress and results must carry.
    pub key: u64,
    /// Grant time.
    pub granted_at: f64,
    /// Last progress (or grant) time.
    pub last_seen: f64,
    /// Last progress message.
    pub progress: Option<Progress>,
}

/// A job row.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// Its row id in the store: the queue's order.
    pub id: JobId,
    /// What it does.
    pub spec: JobSpec,
    /// Where it is: queued, leased, done or failed.
    pub state: JobState,
    /// Attempts granted so far.
    pub attempt: u32,
    /// Reasons of failed attempts.
    pub failures: Vec<String>,
    /// The attempt whose result was accepted.
    pub done_attempt: Option<u32>,
    /// Its worker.
    pub done_worker: Option<String>,
    /// Creation time.
    pub created_at: f64,
    /// Done or failed at.
    pub finished_at: Option<f64>,
    /// The current lease, when leased.
    pub lease: Option<LeaseRow>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trained(iterations: u64, env_steps: u64, budget: BudgetConfig) -> Provenance {
        Provenance {
            schedule: BlendSchedule::Constant { weight: 0.0 },
            budget,
            iterations,
            env_steps,
            train_s: 60.0,
            eval_s: 5.0,
            worker: "w0".into(),
            log: None,
            along: Vec::new(),
        }
    }

    #[test]
    fn what_stopped_a_training_is_read_off_its_budget() {
        let budget = |iterations, env_steps, max_minutes| BudgetConfig {
            iterations,
            env_steps,
            max_minutes,
        };
        assert_eq!(
            trained(100, 7_680, budget(100, None, Some(1.0))).stopped_by(),
            BudgetStop::Iterations
        );
        assert_eq!(
            trained(40, 3_072, budget(100, Some(3_000), None)).stopped_by(),
            BudgetStop::EnvSteps
        );
        // Short of both with a cap set: the cap bound.
        assert_eq!(
            trained(40, 3_072, budget(100, Some(9_000), Some(1.0))).stopped_by(),
            BudgetStop::Minutes
        );
        let mut imported = trained(40, 3_072, budget(100, None, None));
        imported.worker = Provenance::IMPORTED.into();
        assert_eq!(imported.stopped_by(), BudgetStop::Imported);
        assert_eq!(BudgetStop::Minutes.words(), "**minutes cap**");
    }

    #[test]
    fn provenance_stored_before_along_and_eval_s_still_reads() {
        let old = r#"{"schedule":{"kind":"constant","weight":0.0},"budget":{"iterations":3,"max_minutes":null,"env_steps":null},"iterations":3,"env_steps":96,"train_s":1.0,"worker":"w0"}"#;
        let p: Provenance = serde_json::from_str(old).unwrap();
        assert!(p.along.is_empty() && p.eval_s == 0.0 && p.log.is_none());
    }
}
