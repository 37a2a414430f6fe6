//! `pedigree eval --json`'s report: what it writes and what the worker, the
//! benchmarks and the reports read back, as one set of types. The scoring
//! itself (the ladder and the saturating curriculum on real envs) is the
//! sim's; this module holds only the plan it follows and the results it
//! produces.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::commands::Protocol;
use crate::episode::EpisodeEnds;
use crate::score::{ScoreInterval, TerrainEval};

/// Where the ladder's rungs are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LadderPlan {
    /// Shortest rung, m (the curriculum's `d_min` by default).
    pub min: f32,
    /// Longest rung, m: beyond the training curriculum's `d_max`, so a
    /// strong policy is not scored at a cap.
    pub max: f32,
    /// Rungs, evenly spaced from `min` to `max`.
    pub rungs: usize,
    /// Envs (episodes) per rung.
    pub envs_per_rung: usize,
}

impl Default for LadderPlan {
    fn default() -> Self {
        LadderPlan {
            min: 0.5,
            max: 40.0,
            rungs: 16,
            envs_per_rung: 8,
        }
    }
}

impl LadderPlan {
    /// The rung distances, increasing.
    pub fn distances(&self) -> Vec<f32> {
        if self.rungs <= 1 {
            return vec![self.min];
        }
        (0..self.rungs)
            .map(|i| self.min + (self.max - self.min) * i as f32 / (self.rungs - 1) as f32)
            .collect()
    }

    /// Checks the plan, naming the bad argument.
    pub fn validate(&self) -> Result<(), String> {
        if self.rungs == 0 || self.envs_per_rung == 0 {
            return Err("--rungs and --envs-per-rung must be at least 1".into());
        }
        if !(self.min > 0.0 && self.max >= self.min && self.max <= 500.0) {
            return Err(format!(
                "rungs from {} m to {} m: need 0 < min ≤ max ≤ 500",
                self.min, self.max
            ));
        }
        Ok(())
    }
}

/// One rung of the fitted success curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RungPoint {
    /// Distance, m.
    pub distance: f64,
    /// Episodes started from it.
    pub episodes: u32,
    /// Episodes with at least one fetch.
    pub successes: u32,
    /// The monotone fit's P(fetch) there.
    pub fitted: f64,
}

/// d\* of one policy on one terrain by the ladder, and what it was computed
/// from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LadderScore {
    /// d\* with its 95% interval.
    pub score: ScoreInterval,
    /// The success curve, by rung.
    pub curve: Vec<RungPoint>,
    /// Treats per episode, over all rungs.
    pub treats_per_episode: f64,
    /// Mean episode return, over all rungs.
    pub mean_return: f64,
    /// Episodes run.
    pub episodes: u32,
    /// How they ended: a policy that scores low by falling at once reads
    /// differently from one that stands still until the time limit.
    #[serde(default)]
    pub ends: EpisodeEnds,
}

/// What the saturate protocol measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SaturateScore {
    /// The median over envs of each env's mean `d` over the last `patience`
    /// rounds, with a bootstrap interval over envs.
    pub score: ScoreInterval,
    /// Median `d` over the envs after each round (one episode length of steps).
    pub median_by_round: Vec<f64>,
    /// Treats per finished episode.
    pub treats_per_episode: f64,
    /// Episodes finished in all.
    pub episodes: u64,
    /// How they ended (absent from reports written before it was counted).
    #[serde(default)]
    pub ends: EpisodeEnds,
}

/// One terrain's row of the report: the headline score the evolution
/// stores, and each protocol's details for the actions that were scored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TerrainReport {
    /// The headline.
    #[serde(flatten)]
    pub headline: TerrainEval,
    /// The ladder with the policy mean.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ladder_mean: Option<LadderScore>,
    /// The ladder with sampled actions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ladder_sampled: Option<LadderScore>,
    /// The saturating curriculum with the policy mean.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturate_mean: Option<SaturateScore>,
    /// The saturating curriculum with sampled actions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturate_sampled: Option<SaturateScore>,
}

/// `pedigree eval --json`: one checkpoint scored on every terrain it was
/// given, in their order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// The checkpoint's manifest.
    pub checkpoint: PathBuf,
    /// The training iteration it was written at.
    pub iteration: u64,
    /// How it was scored.
    pub protocol: Protocol,
    /// The ladder's rungs (also written for the saturate protocol, whose
    /// ceiling is the ladder's top).
    pub ladder: LadderPlan,
    /// One row per terrain.
    pub terrains: Vec<TerrainReport>,
}

impl EvalReport {
    /// Reads a report `pedigree eval --json --out` wrote; the error names
    /// the file and what is wrong with it.
    pub fn read(path: &Path) -> Result<EvalReport, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| {
            format!(
                "{}: not a `pedigree eval --json` report: {e}",
                path.display()
            )
        })
    }
}

/// `pedigree eval --all-checkpoints --json`: every checkpoint of one run
/// scored the same way, oldest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalAlongRun {
    /// The checkpoints folder they were read from.
    pub checkpoints: PathBuf,
    /// One report per checkpoint scored, by iteration.
    pub reports: Vec<EvalReport>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_reads_back_as_written_and_a_wrong_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let report = EvalReport {
            checkpoint: "ckpt_10.json".into(),
            iteration: 10,
            protocol: Protocol::Ladder,
            ladder: LadderPlan::default(),
            terrains: vec![TerrainReport {
                headline: TerrainEval {
                    terrain: "flat:0:0".into(),
                    score: ScoreInterval::exact(2.0),
                    actions: "mean".into(),
                    treats_per_episode: 1.5,
                    mean_return: Some(3.0),
                    episodes: 128,
                    sampled: None,
                },
                ladder_mean: None,
                ladder_sampled: None,
                saturate_mean: None,
                saturate_sampled: None,
            }],
        };
        let path = dir.path().join("eval.json");
        std::fs::write(&path, serde_json::to_string_pretty(&report).unwrap()).unwrap();
        assert_eq!(EvalReport::read(&path).unwrap(), report);
        // The headline's fields sit on the row itself (flattened).
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(v["terrains"][0]["terrain"], "flat:0:0");
        assert_eq!(v["protocol"], "ladder");
        std::fs::write(&path, "{\"terrains\": []}").unwrap();
        let err = EvalReport::read(&path).unwrap_err();
        assert!(
            err.contains("eval.json") && err.contains("checkpoint"),
            "{err}"
        );
    }
}
