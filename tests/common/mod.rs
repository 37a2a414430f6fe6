//! Helpers shared by the end-to-end tests (each test file is its own crate
//! and uses only some of them).
#![allow(dead_code)]

pub mod evolution;

use std::path::{Path, PathBuf};
use std::process::Command;

/// The binary under test.
pub fn pedigree() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pedigree"))
}

/// Runs `cmd`, asserts that it succeeded (showing its stderr if not) and
/// returns its output.
pub fn succeed(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Opens a report's `index.html` in headless Chromium
/// (`crates/viewer/web/test/report-page.mjs`), which fails on a console
/// error, a network request, a broken link or an image that did not load;
/// returns what the page shows (sections, drawings, nodes, cells, links).
pub fn report_page(index: &Path) -> serde_json::Value {
    assert!(
        Path::new("/usr/bin/chromium").exists(),
        "the report page test needs Debian's chromium (launch/setup --tests installs it as root: apt-get install chromium)"
    );
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../viewer/web/test/report-page.mjs");
    let out = succeed(Command::new("node").arg(script).arg(index));
    let line = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(line.trim()).unwrap_or_else(|e| panic!("{e}: {line}"))
}

/// Runs `cmd`, asserts that it failed and returns its stderr.
pub fn fail(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(!out.status.success(), "expected failure");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A tiny job: two terrains, two envs, a small network, a few iterations.
pub fn tiny_job(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(
        &path,
        format!(
            r#"
name = "{name}"
threads = 1
checkpoint_every = 2
[budget]
iterations = 3
[env]
num_envs = 2
[[env.terrains]]
kind = "flat"
difficulty = 0.0
[[env.terrains]]
kind = "rough"
difficulty = 0.5
[policy]
actor_hidden = [16]
critic_hidden = [16]
[ppo]
steps_per_env = 4
epochs = 1
minibatches = 2
{extra}
"#
        ),
    )
    .unwrap();
    path
}

/// `pedigree train JOB --out OUT`.
pub fn train(job: &Path, out: &Path) -> Command {
    let mut cmd = pedigree();
    cmd.arg("train").arg(job).arg("--out").arg(out);
    cmd
}

/// The header and rows of a metrics CSV.
pub fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    (header, rows)
}

/// One column of [`read_csv`]'s result.
pub fn column(csv: &(Vec<String>, Vec<Vec<f64>>), name: &str) -> Vec<f64> {
    let i = csv
        .0
        .iter()
        .position(|c| c == name)
        .unwrap_or_else(|| panic!("no column {name}"));
    csv.1.iter().map(|r| r[i]).collect()
}

/// The `episodes/…` links of a report's `summary.md`.
pub fn episode_links(summary: &str) -> Vec<String> {
    summary
        .split("](")
        .skip(1)
        .filter_map(|x| x.split(')').next())
        .filter(|x| x.starts_with("episodes/"))
        .map(str::to_string)
        .collect()
}

/// A PNG's size and RGB pixels.
pub fn png_rgb(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let step = info.color_type.samples();
    let px = buf[..info.buffer_size()]
        .chunks(step)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    (info.width, info.height, px)
}

/// Live processes (not this one, not zombies) whose argument list passes
/// `ours`, as (pid, arguments).
pub fn live_processes(ours: impl Fn(&[String]) -> bool) -> Vec<(i32, Vec<String>)> {
    let me = std::process::id() as i32;
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        if pid == me {
            continue;
        }
        let Ok(raw) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        // NUL-terminated arguments; a kernel thread has none.
        let raw = raw.strip_suffix(&[0]).unwrap_or(&raw);
        let args: Vec<String> = if raw.is_empty() {
            Vec::new()
        } else {
            raw.split(|&b| b == 0)
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect()
        };
        let zombie = std::fs::read_to_string(e.path().join("stat"))
            .ok()
            .and_then(|s| {
                s.rsplit_once(')')
                    .map(|(_, r)| r.trim_start().starts_with('Z'))
            })
            .unwrap_or(true);
        if !zombie && ours(&args) {
            out.push((pid, args));
        }
    }
    out
}

/// One sample of a scraped endpoint: its name, labels and value (`None`
/// for NaN).
#[derive(Debug, Clone, serde::Deserialize)]
pub struct Sample {
    pub name: String,
    pub labels: std::collections::BTreeMap<String, String>,
    pub value: Option<f64>,
}

/// Every endpoint named by the Prometheus file_sd target files in
/// `targets` (as `--metrics-targets` writes them), read at `/metrics` and
/// parsed by Python's `prometheus_client` text parser: (target, samples).
/// A process that exits while it is being scraped takes its file with it,
/// as Prometheus would see it: a file gone before it is read, or an
/// endpoint that refuses once its file or its process is gone, is left out.
/// Panics naming the endpoint when a live one does not answer or parse.
pub fn scrape(targets: &Path) -> Vec<(String, Vec<Sample>)> {
    let python = std::env::var("VIRTUAL_ENV")
        .map(|v| format!("{v}/bin/python"))
        .unwrap_or_else(|_| "python3".into());
    let script = r#"
import glob, http.client, json, math, os, sys, urllib.request
from prometheus_client.parser import text_string_to_metric_families
def alive(pid):
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    return True
out = []
for f in sorted(glob.glob(sys.argv[1] + "/*.json")):
    try:
        groups = json.load(open(f))
    except FileNotFoundError:
        continue
    for group in groups:
        for t in group["targets"]:
            try:
                text = urllib.request.urlopen("http://" + t + "/metrics", timeout=20).read().decode()
            except (OSError, http.client.HTTPException):
                if os.path.exists(f) and alive(group["labels"]["__meta_pedigree_pid"]):
                    raise
                continue
            samples = []
            for fam in text_string_to_metric_families(text):
                for s in fam.samples:
                    v = s.value if math.isfinite(s.value) else None
                    samples.append({"name": s.name, "labels": s.labels, "value": v})
            out.append([t, samples])
print(json.dumps(out))
"#;
    let out = Command::new(&python)
        .args(["-c", script])
        .arg(targets)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "scraping the endpoints in {} (prometheus_client: ./launch/setup --tests installs it): {}",
        targets.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The value of `name` with the labels `want` (a subset) in `samples`.
pub fn sample(samples: &[Sample], name: &str, want: &[(&str, &str)]) -> Option<f64> {
    samples
        .iter()
        .find(|s| {
            s.name == name
                && want
                    .iter()
                    .all(|(k, v)| s.labels.get(*k).map(String::as_str) == Some(*v))
        })
        .and_then(|s| s.value)
}

/// The metric names the Grafana dashboard in configs/monitoring asks of
/// Prometheus (`pedigree_*` and `process_*`, label names left out).
pub fn dashboard_metrics() -> Vec<String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs/monitoring/grafana-dashboard.json");
    let dash: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let mut names = Vec::new();
    for panel in dash["panels"].as_array().unwrap() {
        for t in panel["targets"].as_array().unwrap() {
            let expr = t["expr"].as_str().unwrap();
            let mut rest = expr;
            while let Some(i) = rest.find(|c: char| c.is_ascii_lowercase()) {
                rest = &rest[i..];
                let end = rest
                    .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                    .unwrap_or(rest.len());
                let word = &rest[..end];
                if (word.starts_with("pedigree_") || word.starts_with("process_"))
                    && !word.starts_with("pedigree_job")
                    && !word.starts_with("pedigree_run")
                    && !word.starts_with("pedigree_role")
                    && !word.starts_with("pedigree_id")
                {
                    names.push(word.to_string());
                }
                rest = &rest[end..];
            }
        }
    }
    names.sort();
    names.dedup();
    names
}
