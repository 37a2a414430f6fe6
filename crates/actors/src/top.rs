//! `pedigree top`: a live table of a job's processes from their metrics
//! records, refreshed in place; `--once --json` for scripts.

use std::collections::BTreeMap;
use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use pedigree_proto::ipc::{MetricsRecord, Role, IPC_LAYOUT_VERSION};

use crate::ipc;

/// One process's latest record as JSON.
pub fn record_json(r: &MetricsRecord) -> serde_json::Value {
    let role = Role::from_u32(r.role);
    let mut counters = serde_json::Map::new();
    if let Some(role) = role {
        for (c, v) in role.counters().iter().zip(r.counters) {
            counters.insert(c.name.to_string(), serde_json::json!(v));
        }
    }
    let num = |x: f64| {
        if x.is_finite() {
            serde_json::json!(x)
        } else {
            serde_json::Value::Null
        }
    };
    serde_json::json!({
        "role": role.map_or("unknown", |r| r.name()),
        "id": r.id,
        "pid": r.pid,
        "unix_ms": r.unix_ms,
        "steps_per_s": num(r.steps_per_s),
        "rtt_p50_us": num(r.rtt_p50_us),
        "rtt_p99_us": num(r.rtt_p99_us),
        "work_frac": num(r.work_frac),
        "wait_frac": num(r.wait_frac),
        "cpu_pct": num(r.cpu_pct),
        "rss_mib": num(r.rss_mib),
        "counters": counters,
    })
}

/// Integers as they are, small values (learning rates) in scientific
/// notation, the rest with 4 decimals.
fn compact(v: f64) -> String {
    if v.fract() == 0.0 {
        format!("{v:.0}")
    } else if v.abs() < 0.01 {
        format!("{v:.2e}")
    } else {
        format!("{v:.4}")
    }
}

fn table(job: &str, rows: &BTreeMap<(u32, u32, u32), (MetricsRecord, Instant)>) -> String {
    let mut out = format!(
        "pedigree top — job {job} — {} processes\n{:<9} {:>4} {:>8} {:>10} {:>9} {:>9} {:>6} {:>6} {:>8}  counters\n",
        rows.len(),
        "role",
        "id",
        "pid",
        "steps/s",
        "rtt p50µs",
        "rtt p99µs",
        "work",
        "cpu%",
        "rss MiB"
    );
    for (r, seen) in rows.values() {
        let role = Role::from_u32(r.role);
        let counters: Vec<String> = role
            .map(|role| {
                role.counters()
                    .iter()
                    .zip(r.counters)
                    .map(|(c, v)| format!("{}={}", c.name, compact(v)))
                    .collect()
            })
            .unwrap_or_default();
        let stale = if seen.elapsed() > Duration::from_secs(3) {
            " (stale)"
        } else {
            ""
        };
        out.push_str(&format!(
            "{:<9} {:>4} {:>8} {:>10.0} {:>9.1} {:>9.1} {:>5.0}% {:>6.0} {:>8.0}  {}{stale}\n",
            role.map_or("?", |r| r.name()),
            r.id,
            r.pid,
            r.steps_per_s,
            r.rtt_p50_us,
            r.rtt_p99_us,
            100.0 * r.work_frac,
            r.cpu_pct,
            r.rss_mib,
            counters.join(" ")
        ));
    }
    out
}

/// Shows the job's processes. With `once`, listens for `collect` and
/// prints one table (or JSON array); otherwise refreshes every `interval`
/// until interrupted.
pub fn run(job: &str, once: bool, json: bool, interval: Duration, collect: Duration) -> Result<()> {
    let node = ipc::node(&format!("pedigree-top-{job}-{}", std::process::id()))?;
    let sub = ipc::metrics_service(&node, job)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow!("metrics subscriber: {e:?}"))?;
    let mut rows: BTreeMap<(u32, u32, u32), (MetricsRecord, Instant)> = BTreeMap::new();
    let started = Instant::now();
    let mut last_draw: Option<Instant> = None;
    loop {
        while let Some(s) = sub
            .receive()
            .map_err(|e| anyhow!("metrics receive: {e:?}"))?
        {
            let r = *s.payload();
            if r.layout_version == IPC_LAYOUT_VERSION {
                rows.insert((r.role, r.id, r.pid), (r, Instant::now()));
            }
        }
        // Processes that stopped reporting leave the table after a while.
        rows.retain(|_, (_, seen)| seen.elapsed() < Duration::from_secs(10));
        if once {
            if started.elapsed() >= collect {
                if json {
                    let v: Vec<_> = rows.values().map(|(r, _)| record_json(r)).collect();
                    println!("{}", serde_json::to_string_pretty(&v)?);
                } else {
                    print!("{}", table(job, &rows));
                }
                return Ok(());
            }
        } else if last_draw.is_none_or(|t| t.elapsed() >= interval) {
            last_draw = Some(Instant::now());
            let mut out = std::io::stdout().lock();
            // Home and clear-to-end: the table redraws in place.
            write!(out, "\x1b[H\x1b[2J{}", table(job, &rows))?;
            out.flush()?;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}
