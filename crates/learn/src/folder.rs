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

/// The checkpoint manifests written into a checkpoints folder
/// (`ckpt_<iteration>.json`), with their iterations, oldest first;
/// `latest.json` and any other file are left out.
pub fn written_checkpoints(dir: &Path) -> std::io::Result<Vec<(u64, PathBuf)>> {
    let mut written = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        let iteration = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("ckpt_"))
            .and_then(|n| n.strip_suffix(".json"))
            .and_then(|n| n.parse::<u64>().ok());
        if let Some(i) = iteration {
            written.push((i, path));
        }
    }
    written.sort();
    Ok(written)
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
    fn the_written_checkpoints_are_the_manifests_oldest_first() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("checkpoints");
        std::fs::create_dir_all(&dir).unwrap();
        for f in [
            "ckpt_000200.json",
            "ckpt_000100.json",
            "ckpt_000100.safetensors",
            "ckpt_000150.sim",
            "latest.json",
            "ckpt_x.json",
        ] {
            std::fs::write(dir.join(f), b"").unwrap();
        }
        let got = written_checkpoints(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(
            got,
            vec![
                (100, dir.join("ckpt_000100.json")),
                (200, dir.join("ckpt_000200.json"))
            ]
        );
        assert!(
            written_checkpoints(&dir).is_err(),
            "a folder that is not there"
        );
    }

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
