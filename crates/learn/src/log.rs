//! A run's training log: one CSV row per iteration (every logged scalar)
//! and TensorBoard scalars, both under the run folder.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::LearnError;
use crate::folder::RunFolder;
use crate::tb::EventWriter;

/// CSV + TensorBoard writer for one run.
pub struct RunLog {
    csv: BufWriter<File>,
    csv_path: PathBuf,
    columns: Option<Vec<String>>,
    header_written: bool,
    tb: EventWriter,
}

impl RunLog {
    /// Opens `dir/metrics.csv` and a new event file in `dir/tb/`. With
    /// `resume_after = Some(i)` the CSV keeps its rows up to iteration `i`
    /// (rows a crashed run wrote after its last checkpoint are dropped, the
    /// file rewritten atomically) and is appended to; otherwise it starts
    /// empty.
    pub fn open(dir: &Path, resume_after: Option<u64>) -> Result<RunLog, LearnError> {
        std::fs::create_dir_all(dir).map_err(|e| LearnError::io(dir, e))?;
        let folder = RunFolder::new(dir);
        let csv_path = folder.metrics_csv();
        let mut columns = None;
        if let (Some(keep), true) = (resume_after, csv_path.exists()) {
            let f = File::open(&csv_path).map_err(|e| LearnError::io(&csv_path, e))?;
            let mut kept = String::new();
            for (n, line) in BufReader::new(f).lines().enumerate() {
                let line = line.map_err(|e| LearnError::io(&csv_path, e))?;
                if n == 0 {
                    columns = Some(line.split(',').map(str::to_string).collect());
                    kept.push_str(&line);
                    kept.push('\n');
                    continue;
                }
                let it: Option<u64> = line
                    .split(',')
                    .next()
                    .and_then(|x| x.parse::<f64>().ok())
                    .map(|x| x as u64);
                if it.is_some_and(|i| i <= keep) {
                    kept.push_str(&line);
                    kept.push('\n');
                }
            }
            crate::checkpoint::write_atomic(&csv_path, kept.as_bytes())?;
        }
        let file = if columns.is_some() {
            File::options().append(true).open(&csv_path)
        } else {
            File::create(&csv_path)
        }
        .map_err(|e| LearnError::io(&csv_path, e))?;
        Ok(RunLog {
            csv: BufWriter::new(file),
            csv_path,
            header_written: columns.is_some(),
            columns,
            tb: EventWriter::create(&folder.tensorboard())?,
        })
    }

    /// The CSV file.
    pub fn csv_path(&self) -> &Path {
        &self.csv_path
    }

    /// The TensorBoard event file.
    pub fn tb_path(&self) -> &Path {
        self.tb.path()
    }

    /// Logs one iteration. The first row fixes the CSV columns; later rows
    /// write those columns (missing ones empty).
    pub fn log(&mut self, step: u64, scalars: &[(String, f64)]) -> Result<(), LearnError> {
        let columns = self
            .columns
            .get_or_insert_with(|| scalars.iter().map(|(k, _)| k.clone()).collect());
        let mut line = String::new();
        if !self.header_written {
            line.push_str(&columns.join(","));
            line.push('\n');
            self.header_written = true;
        }
        let row: Vec<String> = columns
            .iter()
            .map(|c| {
                scalars
                    .iter()
                    .find(|(k, _)| k == c)
                    .map(|(_, v)| format!("{v}"))
                    .unwrap_or_default()
            })
            .collect();
        line.push_str(&row.join(","));
        line.push('\n');
        self.csv
            .write_all(line.as_bytes())
            .and_then(|_| self.csv.flush())
            .map_err(|e| LearnError::io(&self.csv_path, e))?;
        let tb: Vec<(&str, f32)> = scalars
            .iter()
            .map(|(k, v)| (k.as_str(), *v as f32))
            .collect();
        self.tb.scalars(step as i64, &tb)?;
        export(scalars);
        self.tb.flush()
    }
}

/// Sets each logged scalar as a Prometheus gauge (served where the process
/// has an endpoint, a no-op elsewhere): `terrain/<label>/<stat>` as
/// `pedigree_train_terrain_<stat>{terrain="<label>"}`, any other column as
/// `pedigree_train_<column>`, with every character Prometheus does not
/// allow in a name made `_`.
pub fn export(scalars: &[(String, f64)]) {
    for (name, v) in scalars {
        match name
            .strip_prefix("terrain/")
            .and_then(|r| r.rsplit_once('/'))
        {
            Some((label, stat)) => metrics::gauge!(
                format!("pedigree_train_terrain_{}", metric_word(stat)),
                "terrain" => label.to_string()
            )
            .set(*v),
            None => metrics::gauge!(format!("pedigree_train_{}", metric_word(name))).set(*v),
        }
    }
}

/// `text` with every character but ASCII letters, digits and `_` made `_`.
fn metric_word(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The names of `metrics.csv`'s fixed columns, as the runner writes them
/// ([`crate::runner::IterationReport::scalars`]) and every reader asks
/// for them. Env and process metrics add columns of their own after these.
pub mod column {
    /// Iterations completed.
    pub const ITERATION: &str = "iteration";
    /// Env steps collected so far.
    pub const ENV_STEPS: &str = "env_steps";
    /// Envs that took part in the iteration.
    pub const ENVS: &str = "envs";
    /// `w_i`, the BC weight.
    pub const BC_WEIGHT: &str = "bc_weight";
    /// BC loss on the parents' means.
    pub const BC_MU_LOSS: &str = "loss/bc_mu";
    /// BC loss on the parents' σ.
    pub const BC_SIGMA_LOSS: &str = "loss/bc_sigma";
    /// PPO's clipped surrogate loss.
    pub const SURROGATE_LOSS: &str = "loss/surrogate";
    /// Value loss.
    pub const VALUE_LOSS: &str = "loss/value";
    /// Policy entropy.
    pub const ENTROPY: &str = "entropy";
    /// Approximate KL of the update.
    pub const KL: &str = "kl";
    /// Learning rate in force.
    pub const LEARNING_RATE: &str = "learning_rate";
    /// Gradient norm before clipping.
    pub const GRAD_NORM: &str = "grad_norm";
    /// Mean σ of the policy.
    pub const MEAN_STD: &str = "policy/mean_std";
    /// Fraction of samples a parent labelled.
    pub const LABELLED_FRACTION: &str = "labelled_fraction";
    /// Mean reward per env step.
    pub const MEAN_STEP_REWARD: &str = "reward/mean_step";
    /// Mean return of the episodes that ended.
    pub const MEAN_RETURN: &str = "episode/mean_return";
    /// Mean length of the episodes that ended.
    pub const MEAN_EPISODE_LENGTH: &str = "episode/mean_length";
    /// Env steps per second (collection and update).
    pub const STEPS_PER_S: &str = "perf/steps_per_s";
    /// Seconds spent collecting.
    pub const COLLECT_S: &str = "perf/collect_s";
    /// Seconds spent in the update.
    pub const UPDATE_S: &str = "perf/update_s";
    /// The envs' headline score (median curriculum distance over terrains).
    pub const SCORE: &str = "score";

    /// The median curriculum distance `d` of one terrain's envs.
    pub const MEDIAN_D: &str = "median_d";
    /// Treats fetched per finished episode on one terrain.
    pub const FETCHES_PER_EPISODE: &str = "fetches_per_episode";
    /// The mean difficulty one terrain's envs train on (terrain levels).
    pub const DIFFICULTY: &str = "difficulty";

    /// The column of figure `metric` (one of the per-terrain names above)
    /// of the terrain labelled `label` ([`pedigree_proto::TerrainGenome::label`]):
    /// `terrain/<label>/<metric>`.
    pub fn terrain(label: &str, metric: &str) -> String {
        format!("terrain/{label}/{metric}")
    }
}

/// A run's `metrics.csv` read back: its columns by name, one value per
/// iteration (empty cells read as NaN). The one reader of the format.
#[derive(Debug, Clone, PartialEq)]
pub struct Metrics {
    origin: String,
    columns: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Metrics {
    /// Reads `path` (a `metrics.csv` written by [`RunLog`]).
    pub fn read(path: &Path) -> Result<Metrics, LearnError> {
        let text = std::fs::read_to_string(path).map_err(|e| LearnError::io(path, e))?;
        Metrics::parse(&text, &path.display().to_string())
    }

    /// Parses the text of a `metrics.csv`; `origin` names it in errors. A
    /// cell that is neither empty nor a number is an error naming its row
    /// and column.
    pub fn parse(text: &str, origin: &str) -> Result<Metrics, LearnError> {
        let mut lines = text.lines();
        let columns: Vec<String> = lines
            .next()
            .filter(|h| !h.is_empty())
            .ok_or_else(|| LearnError::Log {
                origin: origin.to_string(),
                message: "empty training log".into(),
            })?
            .split(',')
            .map(str::to_string)
            .collect();
        let mut rows = Vec::new();
        for (n, line) in lines.enumerate() {
            if line.is_empty() {
                continue;
            }
            let row = line
                .split(',')
                .enumerate()
                .map(|(i, x)| {
                    if x.is_empty() {
                        return Ok(f64::NAN);
                    }
                    x.parse().map_err(|e| {
                        let name = columns.get(i).map_or("?", String::as_str);
                        LearnError::Log {
                            origin: origin.to_string(),
                            message: format!("row {}, column `{name}`: `{x}`: {e}", n + 2),
                        }
                    })
                })
                .collect::<Result<Vec<f64>, LearnError>>()?;
            rows.push(row);
        }
        Ok(Metrics {
            origin: origin.to_string(),
            columns,
            rows,
        })
    }

    /// The header and the last row of `path` only, read from the file's
    /// end (a worker polls a growing log): `None` if it has no row yet or
    /// cannot be read.
    pub fn read_last(path: &Path) -> Option<Metrics> {
        use std::io::{Read, Seek, SeekFrom};
        let mut f = File::open(path).ok()?;
        let mut header = String::new();
        BufReader::new(&f).read_line(&mut header).ok()?;
        let len = f.metadata().ok()?.len();
        f.seek(SeekFrom::Start(len.saturating_sub(4096))).ok()?;
        let mut tail = String::new();
        f.read_to_string(&mut tail).ok()?;
        // The last complete line that is not the header.
        let last = tail
            .lines()
            .rev()
            .find(|l| !l.is_empty() && *l != header.trim_end())?;
        let m = Metrics::parse(
            &format!("{}\n{last}\n", header.trim_end()),
            &path.display().to_string(),
        )
        .ok()?;
        (!m.is_empty()).then_some(m)
    }

    /// Iterations logged.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True when no iteration was logged.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The column `name`, one value per iteration; `None` if the log has no such column.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.columns.iter().position(|c| c == name)?;
        Some(
            self.rows
                .iter()
                .map(|r| r.get(i).copied().unwrap_or(f64::NAN))
                .collect(),
        )
    }

    /// The column `name`, or an error naming the log and the column.
    pub fn require(&self, name: &str) -> Result<Vec<f64>, LearnError> {
        self.column(name).ok_or_else(|| LearnError::Log {
            origin: self.origin.clone(),
            message: format!("no `{name}` column"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_become_prometheus_names() {
        assert_eq!(metric_word("policy/mean_std"), "policy_mean_std");
        assert_eq!(metric_word("perf/steps_per_s"), "perf_steps_per_s");
        assert_eq!(metric_word("rough:0.50"), "rough_0_50");
    }

    #[test]
    fn metrics_read_columns_by_name_and_name_what_is_wrong() {
        let m = Metrics::parse("iteration,score,kl\n1,0.5,\n2,1.0,0.01\n", "m.csv").unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!(m.require(column::SCORE).unwrap(), [0.5, 1.0]);
        assert!(m.require(column::KL).unwrap()[0].is_nan(), "empty cell");
        let err = m.require(column::BC_MU_LOSS).unwrap_err().to_string();
        assert!(
            err.contains("m.csv") && err.contains("`loss/bc_mu`"),
            "{err}"
        );
        let err = Metrics::parse("iteration,score\n1,x\n", "m.csv")
            .unwrap_err()
            .to_string();
        assert!(err.contains("row 2, column `score`: `x`"), "{err}");
        assert!(Metrics::parse("", "m.csv").is_err());
    }

    #[test]
    fn the_last_row_is_read_from_the_end_of_a_long_log() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        std::fs::write(&path, "iteration,perf/steps_per_s\n").unwrap();
        assert!(Metrics::read_last(&path).is_none(), "no row yet");
        let mut text = String::from("iteration,perf/steps_per_s\n");
        for i in 1..=2000 {
            text.push_str(&format!("{i},{}\n", 10 * i));
        }
        std::fs::write(&path, &text).unwrap();
        let last = Metrics::read_last(&path).unwrap();
        assert_eq!(last.len(), 1);
        assert_eq!(last.require(column::ITERATION).unwrap(), [2000.0]);
        assert_eq!(last.require(column::STEPS_PER_S).unwrap(), [20000.0]);
    }
}
