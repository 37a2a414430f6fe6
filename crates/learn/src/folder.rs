//! A training run's folder, the one place its layout is spelled out.
//! `pedigree train` writes `runs/<name>/`; `pedigree launch` writes
//! `<out>/<name>/jobs/<job>/` with the process graph's files beside the
//! same run files. Every writer and reader builds its paths here.

use std::path::{Path, PathBuf};

/// The file name of one process's metrics (`<role>-<id>.csv`) inside
/// [`RunFolder::process_metrics`].
pub fn process_metrics_file(role: &str, id: u32) -> String {
    format!("{role}-{id}.csv")
}

/// A run folder: `config.toml`, `metrics.csv`, `tb/`, `checkpoints/`, and
/// for a process graph `metrics/`, `logs/` and `membership.log`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunFolder {
    root: PathBuf,
}

impl RunFolder {
    /// The run folder at `root`.
    pub fn new(root: impl Into<PathBuf>) -> RunFolder {
        RunFolder { root: root.into() }
    }

    /// The folder `pedigree launch --out OUT --job JOB` gives a job file
    /// named `name`: `OUT/<name>/jobs/<JOB>/`.
    pub fn of_graph_job(out: &Path, name: &str, job: &str) -> RunFolder {
        RunFolder::new(out.join(name).join("jobs").join(job))
    }

    /// The folder itself.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// The job file as the run used it.
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// The training log, one row per iteration ([`crate::log::Metrics`]).
    pub fn metrics_csv(&self) -> PathBuf {
        self.root.join("metrics.csv")
    }

    /// TensorBoard event files.
    pub fn tensorboard(&self) -> PathBuf {
        self.root.join("tb")
    }

    /// Checkpoint manifests and weights.
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// The manifest of the newest checkpoint.
    pub fn latest_checkpoint(&self) -> PathBuf {
        self.checkpoints().join("latest.json")
    }

    /// Each process's metrics CSV (a process graph).
    pub fn process_metrics(&self) -> PathBuf {
        self.root.join("metrics")
    }

    /// The metrics CSV of process `role` number `id`.
    pub fn process_metrics_csv(&self, role: &str, id: u32) -> PathBuf {
        self.process_metrics().join(process_metrics_file(role, id))
    }

    /// The children's logs (a process graph).
    pub fn logs(&self) -> PathBuf {
        self.root.join("logs")
    }

    /// Joins and leaves of the sim actors (a process graph).
    pub fn membership_log(&self) -> PathBuf {
        self.root.join("membership.log")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_graph_job_lives_under_its_job_file_s_name() {
        let f = RunFolder::of_graph_job(Path::new("runs"), "child", "child-7");
        assert_eq!(f.path(), Path::new("runs/child/jobs/child-7"));
        assert_eq!(
            f.latest_checkpoint(),
            Path::new("runs/child/jobs/child-7/checkpoints/latest.json")
        );
        assert_eq!(
            f.process_metrics_csv("sim", 2),
            Path::new("runs/child/jobs/child-7/metrics/sim-2.csv")
        );
    }
}
