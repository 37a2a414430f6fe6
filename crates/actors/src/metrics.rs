//! Per-process metrics: every actor publishes one [`MetricsRecord`] a second
//! on `pedigree/<job>/metrics` and appends it to
//! `<job dir>/metrics/<role>-<id>.csv`.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use iceoryx2::port::publisher::Publisher;
use pedigree_proto::ipc::{MetricsRecord, Role, IPC_LAYOUT_VERSION, METRIC_COUNTERS};

use crate::ipc::{metrics_service, Ipc};

/// CPU time and resident memory of this process, from `/proc/self`.
struct ProcSampler {
    ticks_per_s: f64,
    page_bytes: f64,
    last_ticks: Option<(f64, Instant)>,
}

impl ProcSampler {
    fn new() -> ProcSampler {
        // SAFETY: sysconf only reads configuration values.
        let (ticks, page) = unsafe {
            (
                libc::sysconf(libc::_SC_CLK_TCK),
                libc::sysconf(libc::_SC_PAGESIZE),
            )
        };
        ProcSampler {
            ticks_per_s: if ticks > 0 { ticks as f64 } else { 100.0 },
            page_bytes: if page > 0 { page as f64 } else { 4096.0 },
            last_ticks: None,
        }
    }

    fn cpu_ticks() -> Option<f64> {
        let s = std::fs::read_to_string("/proc/self/stat").ok()?;
        // Fields after the parenthesised name: state is field 3, utime 14, stime 15.
        let rest = s.rsplit_once(')')?.1;
        let f: Vec<&str> = rest.split_whitespace().collect();
        Some(f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?)
    }

    /// (% of one core since the last call, resident MiB).
    fn sample(&mut self) -> (f64, f64) {
        let now = Instant::now();
        let cpu = match (Self::cpu_ticks(), self.last_ticks) {
            (Some(t), Some((t0, at))) => {
                let dt = now.duration_since(at).as_secs_f64().max(1e-6);
                self.last_ticks = Some((t, now));
                100.0 * (t - t0) / self.ticks_per_s / dt
            }
            (Some(t), None) => {
                self.last_ticks = Some((t, now));
                0.0
            }
            _ => f64::NAN,
        };
        let rss = std::fs::read_to_string("/proc/self/statm")
            .ok()
            .and_then(|s| s.split_whitespace().nth(1)?.parse::<f64>().ok())
            .map_or(f64::NAN, |pages| {
                pages * self.page_bytes / (1024.0 * 1024.0)
            });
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
    /// Role-specific counters (see [`Role::counter_names`]); the owner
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
                    for c in role.counter_names() {
                        header.push(',');
                        header.push_str(c);
                    }
                    writeln!(f, "{header}").with_context(|| path.display().to_string())?;
                }
                Some(f)
            }
            None => None,
        };
        let mut proc = ProcSampler::new();
        proc.sample();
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
            for c in &rec.counters[..self.role.counter_names().len()] {
                line.push_str(&format!(",{c}"));
            }
            let _ = writeln!(f, "{line}");
        }
        self.last = Some(rec);
        self.window_start = Instant::now();
        self.waiting = Duration::ZERO;
        self.steps = 0.0;
        self.rtt_us.clear();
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
