//! A run's training log: one CSV row per iteration (every logged scalar)
//! and TensorBoard scalars, both under the run folder.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::LearnError;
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
        let csv_path = dir.join("metrics.csv");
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
            tb: EventWriter::create(&dir.join("tb"))?,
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
        self.tb.flush()
    }
}

/// A run's `metrics.csv` read back: its columns by name, one value per
/// iteration (empty or unparsable cells read as NaN).
#[derive(Debug, Clone, PartialEq)]
pub struct Metrics {
    columns: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Metrics {
    /// Reads `path` (a `metrics.csv` written by [`RunLog`]).
    pub fn read(path: &Path) -> Result<Metrics, LearnError> {
        let text = std::fs::read_to_string(path).map_err(|e| LearnError::io(path, e))?;
        let mut lines = text.lines();
        let columns: Vec<String> = lines
            .next()
            .ok_or_else(|| LearnError::Invalid(format!("{}: empty", path.display())))?
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .filter(|l| !l.is_empty())
            .map(|l| {
                l.split(',')
                    .map(|x| x.parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        Ok(Metrics { columns, rows })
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
}
