//! `pedigree sweep` as real processes: a manager and workers over zenoh,
//! tiny networks and a handful of iterations; the report's figures, tables
//! and claims, a resumed sweep, and parents given as checkpoints.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::{episode_links, fail, pedigree, png_rgb, report_page, succeed, train};
use serde_json::Value;

/// Each test runs a whole sweep: one at a time on a small machine.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A tiny sweep config: one family (flat | rough:0.5), 4 envs per sim, 4
/// steps per env, so an iteration is 2 × 4 × 4 = 32 env steps.
fn config(dir: &Path, name: &str, port: u16, body: &str) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(
        &path,
        format!(
            r#"
name = "{name}"
seed = 3
{body}
[control]
listen = "tls/127.0.0.1:{port}"
[evaluation]
rungs = 2
envs_per_rung = 1
max_distance = 2.0
along = {{ checkpoints = 2, rungs = 2, envs_per_rung = 1 }}
[jobs]
lease_s = 30
progress_s = 0.5
envs_per_sim = 4
max_attempts = 2
[job]
threads = 1
checkpoint_every = 2
[job.env.task]
episode_s = 1.0
[job.policy]
actor_hidden = [16]
critic_hidden = [16]
[job.ppo]
steps_per_env = 4
epochs = 1
minibatches = 2
"#
        ),
    )
    .unwrap();
    path
}

const FAMILY: &str = r#"
[[families]]
name = "fr"
[[families.parents]]
terrains = [{ kind = "flat", difficulty = 0.0 }]
[[families.parents]]
terrains = [{ kind = "rough", difficulty = 0.5 }]
"#;

fn sweep(config: &Path, out: &Path) -> std::process::Command {
    let mut c = pedigree();
    c.arg("sweep").arg(config).arg("--out").arg(out);
    c
}

fn status(run: &Path) -> Option<Value> {
    let out = pedigree()
        .arg("status")
        .arg(run)
        .arg("--json")
        .output()
        .unwrap();
    out.status
        .success()
        .then(|| serde_json::from_slice(&out.stdout).ok())
        .flatten()
}

/// Reads a CSV into rows of column → value.
fn csv(path: &Path) -> Vec<HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = split_csv(lines.next().unwrap());
    lines
        .map(|l| header.iter().cloned().zip(split_csv(l)).collect())
        .collect()
}

fn split_csv(line: &str) -> Vec<String> {
    let mut out = vec![String::new()];
    let mut quoted = false;
    for c in line.chars() {
        match c {
            '"' => quoted = !quoted,
            ',' if !quoted => out.push(String::new()),
            c => out.last_mut().unwrap().push(c),
        }
    }
    out
}

/// A PNG that decodes, is a real picture and is not one flat colour.
fn check_png(path: &Path) {
    let (w, h, px) = png_rgb(path);
    assert!(w >= 400 && h >= 300, "{}", path.display());
    let distinct: std::collections::HashSet<&[u8; 3]> = px.iter().collect();
    assert!(distinct.len() > 20, "{} is nearly blank", path.display());
}

#[test]
fn a_tiny_sweep_writes_every_figure_and_table_and_the_summary_agrees_with_the_csv() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("runs");
    // 2 transitions + pure BC + pure RL, two seeds; 6 iterations each.
    let cfg = config(
        dir.path(),
        "tiny-sweep",
        17521,
        &format!(
            r#"
workers = 2
seeds = [1, 2]
{FAMILY}
[transitions]
step = [2]
linear = [4]
[baselines]
pure_bc = true
pure_rl = true
pure_rl_from = []
[budget]
env_steps = 192
[specialist]
iterations = 4
[report]
early_transition = 2
"#
        ),
    );
    let done = succeed(sweep(&cfg, &out).stdin(Stdio::null()));
    let stderr = String::from_utf8_lossy(&done.stderr);
    let run = out.join("tiny-sweep");
    let report = run.join("report");
    for f in [
        "fig2_fr.png",
        "fig3_fr.png",
        "fig2_fr.csv",
        "fig3_fr.csv",
        "along_fr.csv",
        "table_fr.csv",
        "summary.md",
        "sweep.json",
        "pedigree.svg",
        "pedigree.md",
        "scores.png",
    ] {
        assert!(
            report.join(f).exists(),
            "{f} missing; sweep said:\n{stderr}"
        );
    }
    check_png(&report.join("fig2_fr.png"));
    check_png(&report.join("fig3_fr.png"));
    // A recorded episode of the best species on each terrain, linked.
    let summary = std::fs::read_to_string(report.join("summary.md")).unwrap();
    let links = episode_links(&summary);
    assert_eq!(links.len(), 2, "{summary}");
    assert!(links.iter().all(|l| report.join(l).exists()), "{links:?}");

    // Every child trained for the same budget: 6 iterations, on both
    // terrains, with the parents' labels (2 + 8 train jobs, all done).
    let s = status(&run).unwrap();
    let jobs = s["jobs"].as_array().unwrap();
    assert!(jobs.iter().all(|j| j["state"] == "done"), "{jobs:?}");
    assert_eq!(jobs.iter().filter(|j| j["kind"] == "child").count(), 8);
    assert_eq!(jobs.iter().filter(|j| j["kind"] == "specialist").count(), 2);
    let curves = csv(&report.join("fig2_fr.csv"));
    let mut last: HashMap<(String, String), f64> = HashMap::new();
    for r in &curves {
        let it: f64 = r["iteration"].parse().unwrap();
        let e = last
            .entry((r["arm"].clone(), r["seed_index"].clone()))
            .or_default();
        *e = e.max(it);
    }
    assert_eq!(last.len(), 8, "{last:?}");
    assert!(last.values().all(|&it| it == 6.0), "{last:?}");
    // The schedules were applied: step-2 has w = 1, 1, then 0.
    let w: Vec<f64> = curves
        .iter()
        .filter(|r| r["arm"] == "step-2" && r["seed_index"] == "0")
        .map(|r| r["bc_weight"].parse().unwrap())
        .collect();
    assert_eq!(w, [1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    // Pure RL still measures its BC loss against the parents.
    assert!(curves
        .iter()
        .filter(|r| r["arm"] == "rl")
        .all(|r| r["bc_loss"].parse::<f64>().unwrap().is_finite()));

    // The summary's table is the CSV's, number for number.
    let table = csv(&report.join("table_fr.csv"));
    assert_eq!(table.len(), 6, "p0, p1, best, median, pure BC, pure RL");
    let summary = std::fs::read_to_string(report.join("summary.md")).unwrap();
    for row in &table {
        let who = &row["who"];
        let line = summary
            .lines()
            .find(|l| l.starts_with(&format!("| {who} |")))
            .unwrap_or_else(|| panic!("no row for {who} in summary.md:\n{summary}"));
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        for (k, col) in ["flat:0.00", "rough:0.50", "union"].iter().enumerate() {
            let mean = &row[&format!("{col} mean")];
            // A censored d* carries its bound (≥ or ≤) before the number.
            let cell = cells[k + 1].trim_start_matches(['≥', '≤', ' ']);
            assert!(
                cell.starts_with(mean.as_str()),
                "{who} {col}: summary says {cell}, CSV {mean}"
            );
            let (lo, hi) = (&row[&format!("{col} lo")], &row[&format!("{col} hi")]);
            let (lo, hi) = (lo.parse::<f64>().unwrap(), hi.parse::<f64>().unwrap());
            // The summary rounds the exact bounds to 2 decimals, the CSV
            // keeps more: compare within the summary's rounding, not by
            // rounding the CSV's rounded text again.
            let shown: Vec<f64> = cell
                .rsplit_once('[')
                .and_then(|(_, b)| b.strip_suffix(']'))
                .map(|b| b.split(',').map(|x| x.trim().parse().unwrap()).collect())
                .unwrap_or_default();
            assert!(
                shown.len() == 2
                    && (shown[0] - lo).abs() <= 0.0051
                    && (shown[1] - hi).abs() <= 0.0051,
                "{who} {col}: {cell} vs interval [{lo}, {hi}]"
            );
            if row[&format!("{col} seeds")] == "2" {
                let sd = &row[&format!("{col} sd")];
                assert!(
                    cell.contains(&format!("± {sd} [")),
                    "{who} {col}: {cell} vs sd {sd}"
                );
            }
        }
    }
    // Its ranking is Fig. 3's CSV.
    for r in csv(&report.join("fig3_fr.csv")) {
        if r["kind"] == "transition" {
            let line = format!(
                "{}. {} (transition at iteration {}): ",
                r["rank"], r["arm"], r["transition"]
            );
            let entry = summary
                .lines()
                .find(|l| l.starts_with(&line))
                .unwrap_or_else(|| panic!("{line} not in summary:\n{summary}"));
            assert!(
                entry[line.len()..]
                    .trim_start_matches(['≥', '≤', ' '])
                    .starts_with(&r["union_mean"]),
                "{entry} vs {}",
                r["union_mean"]
            );
        }
    }
    // Checkpoints 2 and 4 of each 6-iteration child were scored along
    // the way (32 env steps an iteration), then its end: 64, 128, 192.
    let along = csv(&report.join("along_fr.csv"));
    let mut steps: HashMap<(String, String), Vec<u64>> = HashMap::new();
    for r in &along {
        steps
            .entry((r["arm"].clone(), r["seed_index"].clone()))
            .or_default()
            .push(r["env_steps"].parse().unwrap());
        assert!(
            r["union_d_star"].parse::<f64>().unwrap().is_finite(),
            "{r:?}"
        );
    }
    assert_eq!(steps.len(), 8, "{steps:?}");
    assert!(steps.values().all(|v| v == &[64, 128, 192]), "{steps:?}");
    // The species table says what ended each one's training.
    assert!(summary.contains("| stopped by |"), "{summary}");
    assert!(
        summary.contains("## Policy mean against sampled actions"),
        "{summary}"
    );

    // Each claim has a verdict; with both baselines, transitions at two
    // points and checkpoints along the way, all four can be tested.
    let claims: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("sweep.json")).unwrap()).unwrap();
    let claims = claims["fr"]["claims"].as_array().unwrap();
    assert_eq!(claims.len(), 4);
    for (i, c) in claims.iter().enumerate() {
        // (1), (2) and (4) compare scores or env steps: shown only when
        // the intervals (or the seeds' ranges) separate; (3) is a trend
        // of the BC loss.
        let allowed: &[&str] = if i == 2 {
            &["Holds", "DoesNotHold"]
        } else {
            &["Shown", "NotShown"]
        };
        assert!(allowed.contains(&c["verdict"].as_str().unwrap()), "{c}");
        let text = c["text"].as_str().unwrap();
        assert!(summary.contains(text), "{text}");
    }

    // A finished sweep run again trains nothing and rewrites the report.
    succeed(sweep(&cfg, &out).stdin(Stdio::null()));
    let again = status(&run).unwrap();
    assert_eq!(again["jobs"].as_array().unwrap().len(), jobs.len());
    succeed(sweep(&cfg, &out).arg("--report"));

    // `pedigree report` rewrites the same report and names its page, which
    // renders in headless Chromium with every link and figure in place.
    let printed = succeed(pedigree().arg("report").arg(&run).arg("--no-record"));
    let index = PathBuf::from(String::from_utf8_lossy(&printed.stdout).trim());
    assert_eq!(
        index,
        std::path::absolute(report.join("index.html")).unwrap()
    );
    let page = report_page(&index);
    assert_eq!(page["title"], "Sweep tiny-sweep", "{page}");
    let sections: Vec<&str> = page["sections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(
        sections,
        ["Pedigree", "Scores", "Figures", "Summaries", "Files"]
    );
    // Both drawings hold every species; the best ones link their episodes.
    let species = again["species"].as_array().unwrap().len();
    assert_eq!(page["svgs"], 2, "{page}");
    assert_eq!(
        page["nodes"].as_u64().unwrap() as usize,
        2 * species,
        "{page}"
    );
    assert!(page["node_links"].as_u64().unwrap() >= 2, "{page}");
    // Every score cell carries its interval; both figures are embedded.
    let cells = page["cells"].as_u64().unwrap();
    assert!(
        cells > species as u64 && page["cell_titles"] == cells,
        "{page}"
    );
    assert!(page["images"].as_u64().unwrap() >= 2, "{page}");
}

/// The newest `latest.json` under `dir`.
fn find_checkpoint(dir: &Path) -> PathBuf {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n == "latest.json") {
                found.push(p);
            }
        }
    }
    assert_eq!(found.len(), 1, "{found:?}");
    found.remove(0)
}

#[test]
fn a_sweep_from_given_checkpoints_stopped_half_way_resumes_with_the_missing_runs() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    // The parents, trained beforehand by `pedigree train`.
    let mut parents = Vec::new();
    for (name, kind, difficulty) in [("pflat", "flat", 0.0), ("prough", "rough", 0.5)] {
        let job = dir.path().join(format!("{name}.toml"));
        std::fs::write(
            &job,
            format!(
                r#"
name = "{name}"
threads = 1
[budget]
iterations = 3
[env]
num_envs = 4
[env.task]
episode_s = 1.0
[[env.terrains]]
kind = "{kind}"
difficulty = {difficulty}
[policy]
actor_hidden = [16]
critic_hidden = [16]
[ppo]
steps_per_env = 4
epochs = 1
minibatches = 2
"#
            ),
        )
        .unwrap();
        let runs = dir.path().join("parents");
        succeed(&mut train(&job, &runs));
        parents.push(find_checkpoint(&runs.join(name)));
    }
    let family = format!(
        r#"
[[families]]
name = "fr"
[[families.parents]]
terrains = [{{ kind = "flat", difficulty = 0.0 }}]
checkpoint = "{}"
[[families.parents]]
terrains = [{{ kind = "rough", difficulty = 0.5 }}]
checkpoint = "{}"
"#,
        parents[0].display(),
        parents[1].display()
    );
    let cfg = config(
        dir.path(),
        "resumed-sweep",
        17522,
        &format!(
            r#"
workers = 1
{family}
[transitions]
step = [3]
schedules = [{{ kind = "exp", lambda = 0.5 }}]
[baselines]
pure_bc = false
pure_rl = false
pure_rl_from = [0, 1]
[budget]
env_steps = 320
"#
        ),
    );
    let out = dir.path().join("runs");
    let run = out.join("resumed-sweep");
    let log = dir.path().join("first.log");
    let f = std::fs::File::create(&log).unwrap();
    let mut first = sweep(&cfg, &out)
        .stdin(Stdio::null())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap();
    // Stop it once the first child is in.
    let start = Instant::now();
    loop {
        let children = status(&run)
            .map(|s| {
                s["jobs"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter(|j| j["kind"] == "child" && j["state"] == "done")
                    .count()
            })
            .unwrap_or(0);
        if children >= 1 {
            break;
        }
        assert!(
            first.try_wait().unwrap().is_none(),
            "the sweep ended early:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        assert!(
            start.elapsed() < Duration::from_secs(600),
            "no child finished"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    succeed(
        std::process::Command::new("kill")
            .arg("-TERM")
            .arg(first.id().to_string()),
    );
    assert!(first.wait().unwrap().code().is_some());
    let s = status(&run).unwrap();
    let done_before = s["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|j| j["kind"] == "child" && j["state"] == "done")
        .count();
    assert!(done_before < 4, "stopped too late to test resuming");
    // The imported parents are species without training jobs to run.
    assert!(s["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .all(|j| j["kind"] != "specialist" || j["state"] == "done"));

    // A changed sweep is refused: it names the run folder.
    let changed = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("env_steps = 320", "env_steps = 352");
    let other = dir.path().join("changed.toml");
    std::fs::write(&other, changed).unwrap();
    let err = fail(sweep(&other, &out).stdin(Stdio::null()));
    assert!(err.contains("another config"), "{err}");

    // The same sweep again: the missing runs, each once.
    succeed(sweep(&cfg, &out).stdin(Stdio::null()));
    let s = status(&run).unwrap();
    let jobs = s["jobs"].as_array().unwrap();
    let children: Vec<&Value> = jobs.iter().filter(|j| j["kind"] == "child").collect();
    assert_eq!(children.len(), 4, "step-3, exp-t2, rl-p0, rl-p1: {jobs:?}");
    assert!(children.iter().all(|j| j["state"] == "done"), "{jobs:?}");
    let summary = std::fs::read_to_string(run.join("report").join("summary.md")).unwrap();
    assert!(summary.contains("4 of 4 children trained"), "{summary}");
    // Pure RL from a parent started from that parent's weights.
    let logs = std::fs::read_to_string(run.join("logs").join("worker-w0.log")).unwrap_or_default();
    let launch_logs: String = walk_logs(&run.join("workers"));
    assert!(
        launch_logs.contains("starting from the weights of"),
        "no warm start in the job logs; worker log:\n{logs}"
    );
}

/// Every `launch.log` and learner log under `dir`, concatenated.
fn walk_logs(dir: &Path) -> String {
    let mut out = String::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "log") {
                out.push_str(&std::fs::read_to_string(&p).unwrap_or_default());
            }
        }
    }
    out
}
