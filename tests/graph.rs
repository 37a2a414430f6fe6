//! End-to-end tests of a job as a process graph: `pedigree launch` spawns
//! the real learner, expert and sim processes, which talk over iceoryx2.
//! Each test uses its own job name, so they can run side by side.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

/// Two tiny parents (flat and rough specialists) trained in-process.
fn parents(dir: &Path) -> (PathBuf, PathBuf) {
    let runs = dir.join("runs");
    let mut out = Vec::new();
    for (name, kind) in [("pflat", "flat"), ("prough", "rough")] {
        let job = dir.join(format!("{name}.toml"));
        std::fs::write(
            &job,
            format!(
                "name = \"{name}\"\nthreads = 1\n[budget]\niterations = 1\n[env]\nnum_envs = 2\n[[env.terrains]]\nkind = \"{kind}\"\ndifficulty = 0.5\n[policy]\nactor_hidden = [16]\ncritic_hidden = [16]\n[ppo]\nsteps_per_env = 4\nepochs = 1\nminibatches = 2\n"
            ),
        )
        .unwrap();
        succeed(&mut train(&job, &runs));
        out.push(runs.join(name).join("checkpoints").join("latest.json"));
    }
    (out[0].clone(), out[1].clone())
}

/// A child of both parents on flat and rough, as a graph of two sim
/// actors of 4 envs (one per terrain) and the two experts.
fn child_job(dir: &Path, name: &str, iterations: u64, extra: &str) -> PathBuf {
    let (flat, rough) = parents(dir);
    let job = tiny_job(
        dir,
        name,
        &format!(
            r#"
[schedule]
kind = "exp"
lambda = 0.99
[[experts]]
checkpoint = "{}"
terrains = [0]
[[experts]]
checkpoint = "{}"
terrains = [1]
[graph]
label_timeout_s = 2.0
restart_backoff_s = 0.2
{extra}
[[graph.sims]]
count = 2
envs = 4
"#,
            flat.display(),
            rough.display()
        ),
    );
    with_iterations(job, iterations)
}

/// Sets the job file's `budget.iterations`.
fn with_iterations(job: PathBuf, iterations: u64) -> PathBuf {
    let text = std::fs::read_to_string(&job).unwrap();
    std::fs::write(
        &job,
        text.replace("iterations = 3", &format!("iterations = {iterations}")),
    )
    .unwrap();
    job
}

fn launch(job: &Path, out: &Path) -> Command {
    let mut cmd = pedigree();
    cmd.arg("launch").arg(job).arg("--out").arg(out);
    cmd
}

fn spawn_launch(job: &Path, out: &Path, log: &Path) -> Child {
    spawn_launch_with(job, out, log, &[])
}

fn spawn_launch_with(job: &Path, out: &Path, log: &Path, extra: &[&str]) -> Child {
    let f = std::fs::File::create(log).unwrap();
    launch(job, out)
        .args(extra)
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .stdin(Stdio::null())
        .spawn()
        .unwrap()
}

/// Waits (polling) until `cond` holds; panics with `what` and the job log
/// after a generous hang guard.
fn wait_for(what: &str, log: &Path, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        if start.elapsed() > Duration::from_secs(240) {
            panic!(
                "timed out waiting for {what}; job log:\n{}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The job's metrics.csv as (header, rows), or empty before it exists.
fn job_csv(run: &Path, job: &str) -> (Vec<String>, Vec<Vec<f64>>) {
    let path = run.join("jobs").join(job).join("metrics.csv");
    if !path.exists() || std::fs::read_to_string(&path).unwrap().lines().count() < 2 {
        return (Vec::new(), Vec::new());
    }
    read_csv(&path)
}

fn last(csv: &(Vec<String>, Vec<Vec<f64>>), name: &str) -> Option<f64> {
    if csv.1.is_empty() {
        return None;
    }
    column(csv, name).last().copied()
}

/// Pids by role and id, from `pedigree top --once --json`.
fn processes(job: &str) -> Vec<(String, u64, u32)> {
    let out = succeed(pedigree().args(["top", "--job", job, "--once", "--json"]));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["role"].as_str().unwrap().to_string(),
                r["id"].as_u64().unwrap(),
                r["pid"].as_u64().unwrap() as u32,
            )
        })
        .collect()
}

fn alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .unwrap_or_default()
            .contains(") Z ")
}

fn services(job: &str) -> String {
    let out = succeed(pedigree().args(["ipc", "ls", "--job", job]));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn a_child_job_runs_as_a_graph_and_its_checkpoint_names_both_parents() {
    let dir = tempfile::tempdir().unwrap();
    // Two lanes per sim actor: four actors of 2 envs join, ids 0..=3.
    let job = child_job(dir.path(), "g-child", 3, "lanes = 2");
    let runs = dir.path().join("runs");
    let out = succeed(&mut launch(&job, &runs));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("2 expert(s), 2 sim actor(s)"), "{stderr}");
    let job_dir = runs.join("g-child").join("jobs").join("g-child");
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(job_dir.join("checkpoints").join("latest.json")).unwrap(),
    )
    .unwrap();
    let ckpt = job_dir
        .join("checkpoints")
        .join(manifest["file"].as_str().unwrap_or("ckpt_000003.json"));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&ckpt).unwrap()).unwrap();
    assert_eq!(m["provenance"]["iteration"], 3);
    let parents = m["provenance"]["parents"].as_array().unwrap();
    assert_eq!(parents.len(), 2, "{m}");
    for (p, name) in parents.iter().zip(["pflat", "prough"]) {
        let pm: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(
                dir.path()
                    .join("runs")
                    .join(name)
                    .join("checkpoints")
                    .join("ckpt_000001.json"),
            )
            .unwrap(),
        )
        .unwrap();
        assert_eq!(p, &pm["weights"]["sha256"]);
    }
    let csv = read_csv(&job_dir.join("metrics.csv"));
    // Every env is on a parent's terrain: the experts labelled every sample.
    assert_eq!(column(&csv, "labelled_fraction"), [1.0, 1.0, 1.0]);
    assert_eq!(column(&csv, "envs"), [8.0, 8.0, 8.0]);
    assert!(column(&csv, "loss/bc_mu")
        .iter()
        .all(|x| x.is_finite() && *x > 0.0));
    let membership = std::fs::read_to_string(job_dir.join("membership.log")).unwrap();
    for id in 0..4 {
        assert!(
            membership.contains(&format!("sim {id} (pid")) && membership.contains("with 2 envs"),
            "lane {id} did not join with 2 envs:\n{membership}"
        );
    }
    assert!(membership.contains("4 actors, 8 envs"), "{membership}");
    for f in [
        "launcher-0.csv",
        "learner-0.csv",
        // One metrics file per sim process, named by its first lane.
        "sim-0.csv",
        "sim-2.csv",
        "expert-0.csv",
        "expert-1.csv",
    ] {
        assert!(job_dir.join("metrics").join(f).exists(), "{f}");
    }
    assert_eq!(services("g-child"), "", "iceoryx2 services left behind");
}

#[test]
fn a_running_job_survives_a_killed_sim_takes_attached_ones_and_stops_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    // Every process serves Prometheus metrics on a port of its own.
    let job = child_job(
        dir.path(),
        "g-life",
        1_000_000,
        "metrics_addr = \"127.0.0.1:0\"",
    );
    let runs = dir.path().join("runs");
    let run = runs.join("g-life");
    let log = dir.path().join("launch.log");
    let targets = dir.path().join("targets");
    let mut launcher = spawn_launch_with(
        &job,
        &runs,
        &log,
        &["--metrics-targets", targets.to_str().unwrap()],
    );
    let iteration = || last(&job_csv(&run, "g-life"), "iteration").unwrap_or(0.0);
    wait_for("the first iterations", &log, || iteration() >= 3.0);
    every_process_serves_metrics_that_move(&targets, &log, &iteration);

    // kill -9 one sim actor mid-iteration.
    let mut procs = Vec::new();
    wait_for("both sims in `top`", &log, || {
        procs = processes("g-life");
        procs.iter().filter(|p| p.0 == "sim").count() == 2
    });
    let victim = procs.iter().find(|p| p.0 == "sim" && p.1 == 1).unwrap().2;
    let before = iteration();
    unsafe { libc_kill(victim, 9) };
    wait_for("the launcher to restart sim 1", &log, || {
        std::fs::read_to_string(&log)
            .unwrap()
            .contains("restarting sim 1")
    });
    // The killed sim's target file is removed by its launcher; its
    // successor writes its own.
    wait_for("the restarted sim's metrics target", &log, || {
        let files = target_files(&targets);
        !files
            .iter()
            .any(|f| f.ends_with(&format!("-{victim}.json")))
            && files.iter().filter(|f| f.starts_with("sim-1-")).count() == 1
    });
    let membership = run.join("jobs").join("g-life").join("membership.log");
    wait_for(
        "the restarted sim to join and training to go on",
        &log,
        || {
            std::fs::read_to_string(&membership)
                .unwrap()
                .matches("joined")
                .count()
                >= 3
                && last(&job_csv(&run, "g-life"), "envs") == Some(8.0)
                && iteration() > before + 3.0
        },
    );
    let csv = job_csv(&run, "g-life");
    for c in [
        "loss/surrogate",
        "loss/value",
        "loss/bc_mu",
        "reward/mean_step",
    ] {
        assert!(column(&csv, c).iter().all(|x| x.is_finite()), "NaN in {c}");
    }

    // Attach a third sim actor (4 rough envs in two lanes, ids 9 and 10):
    // the env count rises to 12.
    let mut attached = pedigree()
        .args([
            "sim",
            "--job",
            "g-life",
            "--id",
            "9",
            "--envs",
            "4",
            "--lanes",
            "2",
            "--terrain",
            "rough",
        ])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for("the attached sim to count", &log, || {
        last(&job_csv(&run, "g-life"), "envs") == Some(12.0)
    });
    // Detach it (SIGTERM): both lanes say bye, back to 8.
    unsafe { libc_kill(attached.id(), 15) };
    assert!(attached.wait().unwrap().success());
    wait_for("the detached sim to leave", &log, || {
        last(&job_csv(&run, "g-life"), "envs") == Some(8.0)
    });

    // SIGTERM to the launcher: a final checkpoint, every process gone, no
    // iceoryx2 resources left.
    let pids: Vec<u32> = processes("g-life").iter().map(|p| p.2).collect();
    assert!(pids.len() >= 6, "{pids:?}");
    unsafe { libc_kill(launcher.id(), 15) };
    let status = launcher.wait().unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(status.success(), "{text}");
    assert!(text.contains("writing a checkpoint"), "{text}");
    let latest = run
        .join("jobs")
        .join("g-life")
        .join("checkpoints")
        .join("latest.json");
    assert!(latest.exists());
    for pid in pids {
        assert!(!alive(pid), "process {pid} outlived the launcher");
    }
    assert_eq!(services("g-life"), "", "iceoryx2 services left behind");
    assert_eq!(
        target_files(&targets),
        Vec::<String>::new(),
        "metrics targets left behind"
    );
    let membership = std::fs::read_to_string(&membership).unwrap();
    for event in [
        "joined",
        "left",
        "dropped",
        "gone",
        "continues the curricula",
    ] {
        assert!(membership.contains(event), "no `{event}` in\n{membership}");
    }
}

/// The file_sd target files in `targets`, by name.
fn target_files(targets: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(targets)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".json"))
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    names
}

/// Every process of the job (launcher, learner, two experts, two sims)
/// has its target file, and its endpoint parses as Prometheus text with
/// its labels; between two reads the sims' batch counts, the learner's
/// iteration and the training gauges move; every metric the Grafana
/// dashboard asks of a job is served.
fn every_process_serves_metrics_that_move(targets: &Path, log: &Path, iteration: &dyn Fn() -> f64) {
    wait_for("six metrics targets", log, || {
        target_files(targets).len() == 6
    });
    let roles = |scraped: &[(String, Vec<Sample>)]| {
        let mut r: Vec<String> = scraped
            .iter()
            .map(|(t, s)| {
                let role = s
                    .iter()
                    .find_map(|x| x.labels.get("pedigree_role").cloned())
                    .unwrap_or_else(|| panic!("{t} serves no pedigree_role"));
                assert!(
                    s.iter().all(|x| x.labels.get("pedigree_job").map(String::as_str)
                        == Some("g-life")),
                    "{t}: a series without pedigree_job=\"g-life\""
                );
                assert!(sample(s, "process_cpu_seconds_total", &[]).is_some(), "{t}");
                assert!(
                    sample(s, "process_resident_memory_bytes", &[]).unwrap() > 1e6,
                    "{t}"
                );
                role
            })
            .collect();
        r.sort();
        r
    };
    // Each process reports once a second, the learner's training gauges
    // after its first logged iteration.
    let first = loop {
        let s = scrape(targets);
        let reported = s
            .iter()
            .all(|(_, x)| x.iter().any(|x| x.name == "pedigree_steps_per_second"));
        if reported
            && s.iter()
                .flat_map(|(_, x)| x)
                .any(|x| x.name == "pedigree_train_kl")
        {
            break s;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(
        roles(&first),
        ["expert", "expert", "launcher", "learner", "sim", "sim"]
    );
    let at = iteration();
    wait_for("two more iterations", log, || iteration() >= at + 2.0);
    std::thread::sleep(Duration::from_millis(1500));
    let second = scrape(targets);
    let all = |scraped: &[(String, Vec<Sample>)]| -> Vec<Sample> {
        scraped.iter().flat_map(|(_, s)| s.clone()).collect()
    };
    let (a, b) = (all(&first), all(&second));
    for id in ["0", "1"] {
        let sim = [("pedigree_role", "sim"), ("pedigree_id", id)];
        let batches = |s: &[Sample]| sample(s, "pedigree_sim_batches_total", &sim).unwrap();
        assert!(batches(&b) > batches(&a), "sim {id}'s batches did not move");
        assert_eq!(sample(&b, "pedigree_sim_envs", &sim), Some(4.0));
    }
    let learner = [("pedigree_role", "learner")];
    let it = |s: &[Sample]| sample(s, "pedigree_learner_iteration", &learner).unwrap();
    assert!(it(&b) >= it(&a) + 2.0, "{} → {}", it(&a), it(&b));
    let env_steps = |s: &[Sample]| sample(s, "pedigree_train_env_steps", &learner).unwrap();
    assert!(env_steps(&b) > env_steps(&a));
    let terrains: std::collections::BTreeSet<&str> = b
        .iter()
        .filter(|s| s.name == "pedigree_train_terrain_median_d")
        .filter_map(|s| s.labels.get("terrain").map(String::as_str))
        .collect();
    assert_eq!(terrains.len(), 2, "a median d per terrain: {terrains:?}");
    assert!(sample(&b, "pedigree_expert_labels_total", &[("pedigree_id", "0")]).unwrap() > 0.0);
    assert_eq!(sample(&b, "pedigree_launcher_children", &[]), Some(5.0));
    let served: std::collections::BTreeSet<&str> = b.iter().map(|s| s.name.as_str()).collect();
    for name in dashboard_metrics() {
        if name.starts_with("pedigree_manager_") || name.starts_with("pedigree_worker_") {
            continue; // tests/evolve.rs asks a run's processes for these
        }
        assert!(
            served.contains(name.as_str()),
            "the dashboard asks for {name}, which no process serves"
        );
    }
}

#[test]
fn a_graph_jobs_metrics_say_how_its_episodes_ended() {
    let dir = tempfile::tempdir().unwrap();
    // Episodes of 0.1 s (5 steps). The tiny job restarts its envs at each
    // checkpoint (every 2 iterations of 4 steps), so only episodes shorter
    // than 8 steps ever end.
    let job = tiny_job(dir.path(), "g-ends", "[env.task]\nepisode_s = 0.1");
    let runs = dir.path().join("runs");
    succeed(&mut launch(&job, &runs));
    let csv = job_csv(&runs.join("g-ends"), "g-ends");
    let causes = [
        "time_limit",
        "fell",
        "off_map",
        "tilt",
        "base_contact",
        "knee",
        "non_finite",
    ];
    // The causes came over the obs wire from the sim process: without them
    // the columns would be NaN (no episode seen).
    let fractions: Vec<f64> = causes
        .iter()
        .map(|c| last(&csv, &format!("episode/ended/{c}")).unwrap_or_else(|| panic!("{c}")))
        .collect();
    assert!(
        fractions.iter().all(|f| (0.0..=1.0).contains(f)),
        "{fractions:?}"
    );
    let sum: f64 = fractions.iter().sum();
    assert!((sum - 1.0).abs() < 1e-9, "{fractions:?}");
    assert!(
        fractions[0] > 0.0,
        "no episode ran out its 5 steps: {fractions:?}"
    );
}

#[test]
fn a_sim_with_another_layout_is_refused_naming_both_hashes() {
    let dir = tempfile::tempdir().unwrap();
    // The tiny job (one sim actor by default) with an endless budget.
    let job = with_iterations(tiny_job(dir.path(), "g-layout", ""), 1_000_000);
    let runs = dir.path().join("runs");
    let log = dir.path().join("launch.log");
    let mut launcher = spawn_launch(&job, &runs, &log);
    let run = runs.join("g-layout");
    wait_for("the job to train", &log, || {
        last(&job_csv(&run, "g-layout"), "iteration").unwrap_or(0.0) >= 1.0
    });
    let env = dir.path().join("other.toml");
    std::fs::write(&env, "[obs]\nscan_nx = 5\nscan_ny = 5\n").unwrap();
    let err = fail(
        pedigree()
            .args(["sim", "--job", "g-layout", "--envs", "2", "--env"])
            .arg(&env),
    );
    unsafe { libc_kill(launcher.id(), 15) };
    launcher.wait().unwrap();
    assert!(err.contains("layout mismatch"), "{err}");
    let hashes: Vec<&str> = err
        .split(|c: char| !c.is_ascii_hexdigit())
        .filter(|w| w.len() == 16)
        .collect();
    assert!(hashes.len() >= 2 && hashes[0] != hashes[1], "{err}");
    assert_eq!(services("g-layout"), "");
}

#[test]
fn a_dead_expert_fails_the_job_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let job = child_job(dir.path(), "g-expert", 1_000_000, "restart_limit = 0");
    let runs = dir.path().join("runs");
    let run = runs.join("g-expert");
    let log = dir.path().join("launch.log");
    let mut launcher = spawn_launch(&job, &runs, &log);
    wait_for("the first iterations", &log, || {
        last(&job_csv(&run, "g-expert"), "iteration").unwrap_or(0.0) >= 2.0
    });
    let mut procs = Vec::new();
    wait_for("expert 1 in `top`", &log, || {
        procs = processes("g-expert");
        procs.iter().any(|p| p.0 == "expert" && p.1 == 1)
    });
    let expert = procs
        .iter()
        .find(|p| p.0 == "expert" && p.1 == 1)
        .unwrap()
        .2;
    unsafe { libc_kill(expert, 9) };
    let status = launcher.wait().unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(!status.success(), "{text}");
    assert!(
        text.contains("expert(s) [1]") && text.contains("sent no labels"),
        "{text}"
    );
    assert_eq!(services("g-expert"), "");
}

#[test]
fn a_graph_job_resumes_with_its_curricula() {
    let dir = tempfile::tempdir().unwrap();
    let job = child_job(dir.path(), "g-resume", 4, "");
    let runs = dir.path().join("runs");
    succeed(&mut launch(&job, &runs));
    let ckpts = runs
        .join("g-resume")
        .join("jobs")
        .join("g-resume")
        .join("checkpoints");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpts.join("ckpt_000004.json")).unwrap())
            .unwrap();
    let curricula = &m["train"]["env_state"]["env"]["curricula"];
    for id in ["0", "1"] {
        let d = curricula[id].as_array().unwrap_or_else(|| panic!("{m}"));
        assert_eq!(d.len(), 4);
        assert!(d.iter().all(|x| x.as_f64().unwrap() >= 0.5));
    }
    // Refused without --resume; continued with it.
    let err = fail(&mut launch(&job, &runs));
    assert!(err.contains("already holds checkpoints"), "{err}");
    let out = succeed(launch(&job, &runs).args(["--resume", "--iterations", "6"]));
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(text.contains("resuming g-resume at iteration 4"), "{text}");
    // Each sim goes on with the episodes it saved at the checkpoint (its
    // curricula with them).
    assert_eq!(
        text.matches("goes on with its episodes from ckpt_000004.sim-")
            .count(),
        2,
        "{text}"
    );
    let csv = read_csv(
        &runs
            .join("g-resume")
            .join("jobs")
            .join("g-resume")
            .join("metrics.csv"),
    );
    assert_eq!(column(&csv, "iteration"), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
}

#[test]
fn a_graph_job_s_checkpoints_leave_its_episodes_going() {
    // 0.4 s episodes are 20 steps, 5 iterations of 4: a checkpoint every
    // iteration that restarted the sims (as each once did) would leave no
    // episode to reach its time limit.
    let dir = tempfile::tempdir().unwrap();
    let job = child_job(dir.path(), "g-episodes", 8, "");
    let text = std::fs::read_to_string(&job).unwrap();
    std::fs::write(
        &job,
        format!(
            "{}\n[env.task]\nepisode_s = 0.4\n",
            text.replace("checkpoint_every = 2", "checkpoint_every = 1")
        ),
    )
    .unwrap();
    let runs = dir.path().join("runs");
    succeed(&mut launch(&job, &runs));
    let folder = runs.join("g-episodes").join("jobs").join("g-episodes");
    let csv = job_csv(&runs.join("g-episodes"), "g-episodes");
    let timed_out = last(&csv, "episode/ended/time_limit").unwrap_or_else(|| panic!("{:?}", csv.0));
    assert!(timed_out > 0.0, "some episode ran to its time limit");
    // Only the newest checkpoint keeps the sims' states.
    let mut states: Vec<String> = std::fs::read_dir(folder.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".sim-"))
        .collect();
    states.sort();
    assert_eq!(states, ["ckpt_000008.sim-0", "ckpt_000008.sim-1"]);
    let out = succeed(launch(&job, &runs).args(["--resume", "--iterations", "10"]));
    let text = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        text.matches("goes on with its episodes from ckpt_000008.sim-")
            .count(),
        2,
        "{text}"
    );
    let csv = job_csv(&runs.join("g-episodes"), "g-episodes");
    assert_eq!(column(&csv, "iteration").len(), 10);
}

#[test]
fn a_graph_job_resumes_with_its_terrain_levels() {
    let dir = tempfile::tempdir().unwrap();
    let job = child_job(dir.path(), "g-levels", 4, "");
    // Envs start on levels 0–2 and never move: a promotion needs a fetch
    // from 8 m, and no episode is short enough of fetches to demote.
    let text = std::fs::read_to_string(&job).unwrap();
    std::fs::write(
        &job,
        format!(
            "{text}\n[env.task.terrain_levels]\nlevels = 3\nmax_init_level = 2\n\
             promote_distance = 8.0\ndemote_distance = 0.0\n"
        ),
    )
    .unwrap();
    let runs = dir.path().join("runs");
    succeed(&mut launch(&job, &runs));
    let ckpts = runs
        .join("g-levels")
        .join("jobs")
        .join("g-levels")
        .join("checkpoints");
    let read = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(ckpts.join(name)).unwrap()).unwrap()
    };
    let m = read("ckpt_000004.json");
    let levels = &m["train"]["env_state"]["env"]["levels"];
    for id in ["0", "1"] {
        let l = levels[id].as_array().unwrap_or_else(|| panic!("{m}"));
        assert_eq!(l.len(), 4);
        assert!(l.iter().all(|x| x.as_u64().unwrap() <= 2), "{l:?}");
    }
    // Put every env of sim 0 on level 1 and of sim 1 on level 2: the sims
    // of the resumed job must take them from the checkpoint's curricula,
    // as from one written before the sims saved their episodes (whose
    // states, removed here, would hold the levels they had).
    for id in 0..2 {
        std::fs::remove_file(ckpts.join(format!("ckpt_000004.sim-{id}"))).unwrap();
    }
    for name in ["ckpt_000004.json", "latest.json"] {
        let mut m = read(name);
        m["train"]["env_state"]["env"]["levels"] =
            serde_json::json!({"0": [1, 1, 1, 1], "1": [2, 2, 2, 2]});
        std::fs::write(ckpts.join(name), m.to_string()).unwrap();
    }
    let out = succeed(launch(&job, &runs).args(["--resume", "--iterations", "6"]));
    let text = String::from_utf8_lossy(&out.stderr);
    assert_eq!(text.matches("continues the curricula").count(), 2, "{text}");
    let m = read("ckpt_000006.json");
    assert_eq!(
        m["train"]["env_state"]["env"]["levels"],
        serde_json::json!({"0": [1, 1, 1, 1], "1": [2, 2, 2, 2]}),
        "{m}"
    );
    // The learner logs the difficulty the envs train on, as `pedigree
    // train` does: rough:0.5's envs on levels 1 and 2, between 0.25 and 0.5.
    let csv = job_csv(&runs.join("g-levels"), "g-levels");
    let rough =
        last(&csv, "terrain/rough:0.50/difficulty").unwrap_or_else(|| panic!("{:?}", csv.0));
    assert!((0.25..=0.5).contains(&rough), "{rough}");
}

#[test]
fn a_missing_parent_fails_the_launch_at_once_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let job = child_job(dir.path(), "g-noparent", 3, "");
    let text = std::fs::read_to_string(&job).unwrap();
    let gone = dir
        .path()
        .join("runs")
        .join("prough")
        .join("checkpoints")
        .join("latest.json");
    std::fs::write(
        &job,
        text.replace(&gone.display().to_string(), "/nonexistent/ckpt.json"),
    )
    .unwrap();
    let err = fail(&mut launch(&job, &dir.path().join("runs")));
    assert!(
        err.contains("experts[1]") && err.contains("/nonexistent/ckpt.json"),
        "{err}"
    );
    assert_eq!(services("g-noparent"), "");
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: u32, sig: i32) -> i32;
}
