//! Per-process metrics: every actor publishes one [`MetricsRecord`] a second
//! on `pedigree/<job>/metrics`, appends it to
//! `<job dir>/metrics/<role>-<id>.csv` and sets the same figures as
//! Prometheus gauges and counters (served where the process has an
//! endpoint, `pedigree_monitor`; a no-op elsewhere).

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use iceoryx2::port::publisher::Publisher;
use pedigree_monitor::process::ProcUnits;
use pedigree_proto::ipc::{MetricsRecord, Role, IPC_LAYOUT_VERSION, METRIC_COUNTERS};

use crate::ipc::{metrics_service, Ipc};

/// CPU use over each window and resident memory of this process.
struct ProcSampler {
    units: ProcUnits,
    last_cpu: Option<(f64, Instant)>,
}

impl ProcSampler {
    fn new() -> ProcSampler {
        ProcSampler {
            units: ProcUnits::new(),
            last_cpu: None,
        }
    }

    /// (% of one core since the last call, resident MiB).
    fn sample(&mut self) -> (f64, f64) {
        let now = Instant::now();
        let cpu = match (self.units.cpu_seconds(), self.last_cpu) {
            (Some(t), Some((t0, at))) => {
                let dt = now.duration_since(at).as_secs_f64().max(1e-6);
                self.last_cpu = Some((t, now));
                100.0 * (t - t0) / dt
            }
            (Some(t), None) => {
                self.last_cpu = Some((t, now));
                0.0
            }
            _ => f64::NAN,
        };
        let rss = self
            .units
            .resident_bytes()
            .map_or(f64::NAN, |b| b / (1024.0 * 1024.0));
        (cpu, rss)
    }
}

/// Percentile of a sorted sample (nearest rank).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// Collects one process's figures and reports them once a second.
pub struct Reporter {
    role: Role,
    id: u32,
    publisher: Option<Publisher<Ipc, MetricsRecord, ()>>,
    csv: Option<File>,
    proc: ProcSampler,
    window_start: Instant,
    waiting: Duration,
    wait_since: Option<Instant>,
    steps: f64,
    rtt_us: Vec<f64>,
    /// Role-specific counters (see [`Role::counters`]); the owner
    /// writes them, the reporter sends them as they are.
    pub counters: [f64; METRIC_COUNTERS],
    /// The last record sent.
    pub last: Option<MetricsRecord>,
}

impl Reporter {
    /// A reporter for `role`/`id` publishing on `job`'s metrics stream and
    /// appending to `csv_dir/<role>-<id>.csv` (when given).
    pub fn new(
        node: &iceoryx2::node::Node<Ipc>,
        job: &str,
        role: Role,
        id: u32,
        csv_dir: Option<&Path>,
    ) -> Result<Reporter> {
        let publisher = metrics_service(node, job)?
            .publisher_builder()
            .create()
            .map_err(|e| anyhow!("metrics publisher: {e:?}"))?;
        let csv = match csv_dir {
            Some(dir) => {
                std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
                let path = dir.join(pedigree_learn::folder::process_metrics_file(
                    role.name(),
                    id,
                ));
                let fresh = !path.exists();
                let mut f = OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&path)
                    .with_context(|| path.display().to_string())?;
                if fresh {
                    let mut header = "unix_ms,pid,steps_per_s,rtt_p50_us,rtt_p99_us,work_frac,wait_frac,cpu_pct,rss_mib".to_string();
                    for c in role.counters() {
                        header.push(',');
                        header.push_str(c.name);
                    }
                    writeln!(f, "{header}").with_context(|| path.display().to_string())?;
                }
                Some(f)
            }
            None => None,
        };
        let mut proc = ProcSampler::new();
        proc.sample();
        describe(role);
        Ok(Reporter {
            role,
            id,
            publisher: Some(publisher),
            csv,
            proc,
            window_start: Instant::now(),
            waiting: Duration::ZERO,
            wait_since: None,
            steps: 0.0,
            rtt_us: Vec::new(),
            counters: [0.0; METRIC_COUNTERS],
            last: None,
        })
    }

    /// Marks the start of a wait (blocking on the wait set).
    pub fn wait_begin(&mut self) {
        self.wait_since = Some(Instant::now());
    }

    /// Marks the end of a wait.
    pub fn wait_end(&mut self) {
        if let Some(t) = self.wait_since.take() {
            self.waiting += t.elapsed();
        }
    }

    /// Adds time spent waiting, measured elsewhere.
    pub fn add_wait(&mut self, d: Duration) {
        self.waiting += d;
    }

    /// Counts `n` steps (env steps, labels, …) of work done.
    pub fn add_steps(&mut self, n: f64) {
        self.steps += n;
    }

    /// Records one batch round trip, µs.
    pub fn add_rtt_us(&mut self, us: f64) {
        if self.rtt_us.len() < 100_000 {
            self.rtt_us.push(us);
        }
    }

    /// Sends the record of the window when a second has passed; returns
    /// whether it did.
    pub fn tick(&mut self) -> bool {
        let span = self.window_start.elapsed();
        if span < Duration::from_secs(1) {
            return false;
        }
        self.flush(span);
        true
    }

    fn flush(&mut self, span: Duration) {
        let secs = span.as_secs_f64().max(1e-6);
        let mut waiting = self.waiting;
        if let Some(t) = self.wait_since {
            // A wait in progress counts up to now, and goes on in the next window.
            waiting += t.elapsed();
            self.wait_since = Some(Instant::now());
        }
        self.rtt_us.sort_by(f64::total_cmp);
        let (cpu, rss) = self.proc.sample();
        let wait_frac = (waiting.as_secs_f64() / secs).min(1.0);
        let rec = MetricsRecord {
            layout_version: IPC_LAYOUT_VERSION,
            role: self.role as u32,
            id: self.id,
            pid: std::process::id(),
            unix_ms: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_millis() as u64),
            steps_per_s: self.steps / secs,
            rtt_p50_us: percentile(&self.rtt_us, 0.5),
            rtt_p99_us: percentile(&self.rtt_us, 0.99),
            work_frac: 1.0 - wait_frac,
            wait_frac,
            cpu_pct: cpu,
            rss_mib: rss,
            counters: self.counters,
        };
        if let Some(p) = &self.publisher {
            // A full or vanished `top` must not stop the actor.
            let _ = p.send_copy(rec);
        }
        if let Some(f) = &mut self.csv {
            let mut line = format!(
                "{},{},{:.1},{:.2},{:.2},{:.4},{:.4},{:.1},{:.1}",
                rec.unix_ms,
                rec.pid,
                rec.steps_per_s,
                rec.rtt_p50_us,
                rec.rtt_p99_us,
                rec.work_frac,
                rec.wait_frac,
                rec.cpu_pct,
                rec.rss_mib
            );
            for c in &rec.counters[..self.role.counters().len()] {
                line.push_str(&format!(",{c}"));
            }
            let _ = writeln!(f, "{line}");
        }
        export(&rec, self.role);
        self.last = Some(rec);
        self.window_start = Instant::now();
        self.waiting = Duration::ZERO;
        self.steps = 0.0;
        self.rtt_us.clear();
    }
}

/// The `# HELP` of every metric [`export`] sets for `role`.
fn describe(role: Role) {
    metrics::describe_gauge!(
        "pedigree_steps_per_second",
        "Env steps (sim), labels (expert) or env steps served (learner) in the last second."
    );
    metrics::describe_gauge!(
        "pedigree_batch_round_trip_p50_seconds",
        "Median batch round trip in the last second, s."
    );
    metrics::describe_gauge!(
        "pedigree_batch_round_trip_p99_seconds",
        "99th percentile batch round trip in the last second, s."
    );
    metrics::describe_gauge!(
        "pedigree_busy_ratio",
        "Fraction of the last second spent working."
    );
    metrics::describe_gauge!(
        "pedigree_waiting_ratio",
        "Fraction of the last second spent waiting."
    );
    for c in role.counters() {
        if c.total {
            metrics::describe_counter!(c.metric, c.help);
        } else {
            metrics::describe_gauge!(c.metric, c.help);
        }
    }
}

/// Sets the record's figures as Prometheus metrics, the role's counters
/// by their [`Role::counters`] names.
fn export(rec: &MetricsRecord, role: Role) {
    metrics::gauge!("pedigree_steps_per_second").set(rec.steps_per_s);
    metrics::gauge!("pedigree_batch_round_trip_p50_seconds").set(rec.rtt_p50_us * 1e-6);
    metrics::gauge!("pedigree_batch_round_trip_p99_seconds").set(rec.rtt_p99_us * 1e-6);
    metrics::gauge!("pedigree_busy_ratio").set(rec.work_frac);
    metrics::gauge!("pedigree_waiting_ratio").set(rec.wait_frac);
    for (c, v) in role.counters().iter().zip(rec.counters) {
        let v = v * c.scale;
        if c.total {
            metrics::counter!(c.metric).absolute(v.max(0.0).round() as u64);
        } else {
            metrics::gauge!(c.metric).set(v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::percentile;

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 50.0);
        assert_eq!(percentile(&v, 0.99), 99.0);
        assert!(percentile(&[], 0.5).is_nan());
    }
}
