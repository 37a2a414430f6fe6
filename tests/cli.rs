//! End-to-end tests of the `pedigree` binary: each spawns the real process.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;

fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn terrain_render_writes_a_png_per_genome() {
    let dir = tempfile::tempdir().unwrap();
    succeed(
        pedigree()
            .args(["terrain", "render", "stairs_up:0.5:7", "rough:1:3", "--out"])
            .arg(dir.path()),
    );
    for name in ["stairs_up_0.5_7.png", "rough_1_3.png"] {
        let (w, h, pixels) = decode_png(&dir.path().join(name));
        assert_eq!((w, h), (482, 482));
        let distinct: std::collections::HashSet<_> = pixels.chunks(3).collect();
        assert!(distinct.len() > 20, "{name} shows relief, not one colour");
    }
}

#[test]
fn terrain_render_refuses_a_bad_genome_clearly() {
    let err = fail(pedigree().args(["terrain", "render", "lava:0.5"]));
    assert!(
        err.contains("lava") && err.contains("unknown terrain type"),
        "{err}"
    );
}

#[test]
fn a_sim_with_more_lanes_than_envs_is_refused_before_it_joins() {
    for (envs, lanes) in [("2", "3"), ("2", "0")] {
        let err = fail(pedigree().args([
            "sim",
            "--job",
            "no-such-job",
            "--envs",
            envs,
            "--lanes",
            lanes,
            "--connect-timeout",
            "0.1",
        ]));
        assert!(
            err.contains(&format!("{lanes} lanes for {envs} envs")),
            "{err}"
        );
    }
}

#[test]
fn bench_sim_json_prints_its_figures() {
    let out = succeed(pedigree().args([
        "bench",
        "sim",
        "--envs",
        "2",
        "--terrain",
        "rough",
        "--seconds",
        "0.5",
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "env_steps_per_s_per_core",
        "physics_steps_per_s",
        "us_per_env_step",
    ] {
        assert!(v[key].as_f64().unwrap() > 0.0, "{key}: {v}");
    }
    let ratio = v["physics_steps_per_s"].as_f64().unwrap()
        / v["env_steps_per_s_per_core"].as_f64().unwrap();
    assert!((ratio - 4.0).abs() < 1e-6, "decimation 4");
}

#[test]
fn rollout_reports_terrains_and_writes_summary_and_pictures() {
    let dir = tempfile::tempdir().unwrap();
    succeed(
        pedigree()
            .args([
                "rollout",
                "--terrain",
                "flat:0",
                "obstacles:0.5:1",
                "--envs",
                "2",
                "--seconds",
                "1",
                "--out",
            ])
            .arg(dir.path()),
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["policy_steps"], 50);
    assert_eq!(summary["terrains"].as_array().unwrap().len(), 2);
    assert_eq!(summary["nan_resets"], 0);
    let per_env = summary["per_env"].as_array().unwrap();
    assert_eq!(per_env.len(), 2);
    assert_eq!(per_env[1]["terrain_id"], 1);
    assert!(per_env[0]["distance"].as_f64().unwrap() >= 0.5);
    assert!(dir.path().join("terrain_1_obstacles.png").exists());
}

#[test]
fn a_bad_config_file_names_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[task.curriculum]\nepsilon = -1.0\n").unwrap();
    let err = fail(pedigree().args(["rollout", "--config"]).arg(&cfg));
    assert!(
        err.contains("bad.toml") && err.contains("task.curriculum.epsilon"),
        "{err}"
    );
}

#[test]
fn train_writes_a_run_resumes_it_and_a_child_distils_from_it() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let job = tiny_job(dir.path(), "tiny", "");
    let out = succeed(&mut train(&job, &runs));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("3 iterations"), "{stdout}");
    let run = runs.join("tiny");
    for f in [
        "config.toml",
        "metrics.csv",
        "checkpoints/ckpt_000002.json",
        "checkpoints/ckpt_000003.json",
        "checkpoints/latest.json",
        "checkpoints/ckpt_000003.safetensors",
    ] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let csv = read_csv(&run.join("metrics.csv"));
    assert_eq!(column(&csv, "iteration"), [1.0, 2.0, 3.0]);
    for name in [
        "bc_weight",
        "loss/bc_mu",
        "loss/bc_sigma",
        "loss/surrogate",
        "loss/value",
        "entropy",
        "kl",
        "learning_rate",
        "terrain/rough:0.50/median_d",
    ] {
        assert!(
            column(&csv, name).iter().all(|v| v.is_finite()),
            "{name} logged every iteration"
        );
    }

    // A second start would overwrite the run: refused, nothing touched.
    let err = fail(&mut train(&job, &runs));
    assert!(err.contains("--resume"), "{err}");
    // Resume continues the iteration count and the CSV.
    succeed(train(&job, &runs).args(["--resume", "--iterations", "5"]));
    let csv = read_csv(&run.join("metrics.csv"));
    assert_eq!(column(&csv, "iteration"), [1.0, 2.0, 3.0, 4.0, 5.0]);

    // TensorBoard's own reader reads our event files.
    let python = std::env::var("VIRTUAL_ENV")
        .map(|v| format!("{v}/bin/python"))
        .unwrap_or_else(|_| "python3".into());
    let script = r#"
import glob, sys
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
n = 0
for f in sorted(glob.glob(sys.argv[1] + "/events.out.tfevents.*")):
    acc = EventAccumulator(f); acc.Reload()
    n += len(acc.Scalars("loss/surrogate"))
print(n)
"#;
    let out = Command::new(&python)
        .args(["-c", script])
        .arg(run.join("tb"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "tensorboard could not read the events (launch/setup --tests installs it into .venv): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        "5",
        "3 + 2 surrogate scalars"
    );

    // A child trained from the parent on terrain 0 only: half the samples
    // are labelled, and the schedule gives w = λ^i.
    let parent = run.join("checkpoints/latest.json");
    let child = tiny_job(
        dir.path(),
        "child",
        &format!(
            "[schedule]\nkind = \"exp\"\nlambda = 0.5\n[[experts]]\ncheckpoint = {:?}\nterrains = [0]\n",
            parent.to_str().unwrap()
        ),
    );
    succeed(train(&child, &runs).args(["--iterations", "2"]));
    let csv = read_csv(&runs.join("child/metrics.csv"));
    assert_eq!(column(&csv, "bc_weight"), [1.0, 0.5]);
    assert_eq!(column(&csv, "labelled_fraction"), [0.5, 0.5]);
    assert!(
        column(&csv, "loss/bc_sigma").iter().all(|&v| v > 0.0),
        "σ_E is the parent's real std"
    );
    let manifest = std::fs::read_to_string(runs.join("child/checkpoints/latest.json")).unwrap();
    assert!(manifest.contains("\"parents\": [\n      \""), "{manifest}");

    // Eval prints per-terrain scores, deterministically.
    let eval_at = |checkpoint: &Path, extra: &[&str]| {
        let out = succeed(
            pedigree()
                .arg("eval")
                .arg(checkpoint)
                .args([
                    "--terrains",
                    "flat:0",
                    "rough:0.3",
                    "--rungs",
                    "3",
                    "--envs-per-rung",
                    "2",
                    "--max-distance",
                    "3",
                    "--json",
                ])
                .args(extra),
        );
        String::from_utf8(out.stdout).unwrap()
    };
    let eval = |extra: &[&str]| eval_at(&parent, extra);
    let a = eval(&[]);
    let v: serde_json::Value = serde_json::from_str(&a).unwrap();
    let rows = v["terrains"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "{a}");
    for r in rows {
        // d* with its interval for the mean, and for sampled actions beside it.
        let (d, lo, hi) = (
            r["score"]["d_star"].as_f64().unwrap(),
            r["score"]["lo"].as_f64().unwrap(),
            r["score"]["hi"].as_f64().unwrap(),
        );
        assert!(lo <= d && d <= hi && (0.5..=3.0).contains(&d), "{r}");
        assert_eq!(r["actions"], "mean");
        assert!(r["sampled"]["d_star"].is_f64(), "{r}");
        assert_eq!(r["ladder_mean"]["curve"].as_array().unwrap().len(), 3);
        assert_eq!(r["episodes"], 6);
    }
    assert!(a.contains("\"terrain\": \"rough:0.3"), "{a}");
    assert_eq!(a, eval(&[]), "eval is deterministic for a seed");
    assert_ne!(
        a,
        eval(&["--seed", "7"]),
        "another seed meets other episodes"
    );

    // Every checkpoint of the run in turn (given the run folder), oldest
    // first, scored as the one checkpoint is, and drawn.
    let plot = dir.path().join("along.png");
    let along = eval_at(
        &run,
        &["--all-checkpoints", "--plot", plot.to_str().unwrap()],
    );
    let iterations = |json: &str| -> Vec<u64> {
        let v: serde_json::Value = serde_json::from_str(json).unwrap();
        v["reports"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["iteration"].as_u64().unwrap())
            .collect()
    };
    assert_eq!(
        iterations(&along),
        [2, 3, 4, 5],
        "checkpoint_every 2, and each run's end"
    );
    let v: serde_json::Value = serde_json::from_str(&along).unwrap();
    let reports = v["reports"].as_array().unwrap();
    let last: serde_json::Value = serde_json::from_str(&a).unwrap();
    assert_eq!(
        reports[3]["terrains"], last["terrains"],
        "the last is scored as alone"
    );
    assert_eq!(&std::fs::read(&plot).unwrap()[..4], b"\x89PNG");
    // --every keeps the multiples and the last.
    assert_eq!(
        iterations(&eval_at(&run, &["--all-checkpoints", "--every", "4"])),
        [4, 5]
    );

    // Bad arguments are named.
    for (args, words) in [
        (&["--rungs", "0"][..], "--rungs"),
        (&["--max-distance", "500"][..], "--max-distance"),
        (&["--protocol", "median"][..], "--protocol"),
        (
            &["--protocol", "saturate", "--patience", "0"][..],
            "--patience",
        ),
        (&["--all-checkpoints"][..], "is not a folder"),
        (&["--all-checkpoints", "--every", "0"][..], "--every"),
        (&["--plot", "along.png"][..], "--all-checkpoints"),
    ] {
        let err = fail(
            pedigree()
                .arg("eval")
                .arg(&parent)
                .args(["--terrains", "flat:0"])
                .args(args),
        );
        assert!(err.contains(words), "{args:?}: {err}");
    }
    // learn-curve refuses, before it trains, a ladder it could not score
    // and a count of checkpoints without the last.
    let curve = dir.path().join("curve");
    for (args, words) in [
        (["--max-distance", "500"], "--max-distance 500"),
        (["--last-checkpoints", "0"], "--last-checkpoints"),
        (["--checkpoint-every", "0"], "--checkpoint-every"),
    ] {
        let err = fail(
            pedigree()
                .args(["bench", "learn-curve"])
                .arg(&child)
                .args(args)
                .arg("--out")
                .arg(&curve),
        );
        assert!(err.contains(words), "{args:?}: {err}");
        assert!(!curve.exists(), "{args:?}: nothing was trained");
    }

    // An env whose observation layout differs is refused by the checkpoint.
    let other = dir.path().join("other_env.toml");
    std::fs::write(&other, "[obs]\nscan_nx = 9\n").unwrap();
    let err = fail(
        pedigree()
            .arg("eval")
            .arg(&parent)
            .args(["--terrains", "flat:0", "--env"])
            .arg(&other),
    );
    assert!(err.contains("spec.obs_dim"), "{err}");
    // So is another robot of the same shape (twelve joints): the A1, given
    // as its env file or as its job file (whose `[env]` is taken, its URDF
    // found beside it).
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    for env in ["configs/robots/a1.toml", "configs/jobs/a1-flat.toml"] {
        let err = fail(
            pedigree()
                .arg("eval")
                .arg(&parent)
                .args(["--terrains", "flat:0", "--env"])
                .arg(root.join(env)),
        );
        assert!(
            err.contains("spec.layout_hash") && err.contains("another robot"),
            "{env}: {err}"
        );
    }
}

#[test]
fn a_name_that_cannot_be_a_path_is_refused_by_every_command_with_one_rule() {
    let rule = "a name is 1–64 ASCII letters, digits";
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let long = "n".repeat(65);
    let refusals = [
        ("", "is empty"),
        (".", "starts with `.`"),
        ("..", "starts with `.`"),
        (".hidden", "starts with `.`"),
        ("-flag", "starts with `-`"),
        ("a/b", "a path separator"),
        ("..\\b", "a path separator"),
        (long.as_str(), "is 65 bytes long"),
    ];
    // In a job file: `train` and `launch` take the run and job name from it,
    // so a name that trains in process also launches as a graph.
    let job = tiny_job(dir.path(), "named", "");
    let text = std::fs::read_to_string(&job).unwrap();
    for (bad, why) in &refusals {
        let escaped = bad.replace('\\', "\\\\");
        std::fs::write(
            &job,
            text.replace("name = \"named\"", &format!("name = \"{escaped}\"")),
        )
        .unwrap();
        for command in ["train", "launch"] {
            let err = fail(pedigree().arg(command).arg(&job).arg("--out").arg(&runs));
            assert!(
                err.contains("named.toml") && err.contains(why) && err.contains(rule),
                "{command} with name {bad:?}: {err}"
            );
        }
    }
    assert!(!runs.exists(), "a refused name leaves no folder");
    // On a command line: every flag that names a job, run or worker.
    let good = tiny_job(dir.path(), "good", "");
    for (bad, why) in &refusals {
        let value = |flag: &str| format!("{flag}={bad}");
        let commands: [Vec<std::ffi::OsString>; 7] = [
            vec!["launch".into(), good.clone().into(), value("--job").into()],
            vec!["worker".into(), value("--run").into()],
            vec![
                "worker".into(),
                "--run".into(),
                "q".into(),
                value("--id").into(),
            ],
            vec!["sim".into(), value("--job").into()],
            vec!["top".into(), value("--job").into(), "--once".into()],
            vec!["ipc".into(), "ls".into(), value("--job").into()],
            vec!["ipc".into(), "clean".into(), value("--job").into()],
        ];
        for argv in commands {
            let err = fail(pedigree().args(&argv));
            assert!(err.contains(why) && err.contains(rule), "{argv:?}: {err}");
        }
    }
}

#[test]
fn train_refuses_a_bad_job_and_a_missing_parent_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let job = tiny_job(dir.path(), "bad", "clip = -1\n");
    let err = fail(&mut train(&job, dir.path()));
    assert!(
        err.contains("bad.toml") && err.contains("ppo.clip"),
        "{err}"
    );
    let job = tiny_job(
        dir.path(),
        "orphan",
        "[schedule]\nkind = \"constant\"\nweight = 1.0\n[[experts]]\ncheckpoint = \"nowhere.json\"\nterrains = [1]\n",
    );
    let err = fail(&mut train(&job, dir.path()));
    assert!(
        err.contains("experts[0]") && err.contains("nowhere.json"),
        "{err}"
    );
    assert!(
        !dir.path().join("orphan").exists(),
        "a job that cannot start leaves no run folder"
    );
}

/// The columns of a run's `metrics.csv` that are functions of its seeds
/// (every column but timings), row by row.
fn learning_columns(run: &Path) -> Vec<(String, Vec<u64>)> {
    let csv = read_csv(&run.join("metrics.csv"));
    csv.0
        .iter()
        .filter(|name| {
            !name.starts_with("perf/") && !name.contains("time") && !name.contains("elapsed")
        })
        .map(|name| {
            let bits = column(&csv, name).iter().map(|v| v.to_bits()).collect();
            (name.clone(), bits)
        })
        .collect()
}

#[test]
fn checkpoints_leave_episodes_going_and_a_resume_retraces_the_run() {
    // 0.4 s episodes are 20 steps, 5 iterations of 4: a checkpoint every
    // iteration that cut them would leave no episode to reach its limit.
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let job = |name: &str, every: u32| {
        let path = tiny_job(dir.path(), name, "[env.task]\nepisode_s = 0.4\n");
        let text = std::fs::read_to_string(&path).unwrap();
        let text = text.replace(
            "checkpoint_every = 2",
            &format!("checkpoint_every = {every}"),
        );
        std::fs::write(&path, text.replace("iterations = 3", "iterations = 12")).unwrap();
        path
    };
    let (never, every) = (job("never", 100), job("every", 1));
    succeed(&mut train(&never, &runs));
    let out = succeed(train(&every, &runs).args(["--iterations", "7"]));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("episodes in progress kept in the checkpoint"),
        "{stdout}"
    );
    succeed(train(&every, &runs).args(["--resume"]));
    let (a, b) = (
        learning_columns(&runs.join("never")),
        learning_columns(&runs.join("every")),
    );
    assert_eq!(a.len(), b.len());
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert_eq!(
            x, y,
            "`{name}` with a checkpoint every iteration and a resume at 7"
        );
    }
    let csv = read_csv(&runs.join("never/metrics.csv"));
    let timed_out = column(&csv, "episode/ended/time_limit");
    assert!(
        timed_out.last().is_some_and(|&f| f > 0.0),
        "some episode ran to its time limit: {timed_out:?}"
    );
    // Only the newest checkpoint keeps its episodes (megabytes each).
    let sims: Vec<String> = std::fs::read_dir(runs.join("every/checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".sim"))
        .collect();
    assert_eq!(sims, ["ckpt_000012.sim"]);
}

#[test]
fn a_run_killed_mid_training_resumes_to_the_same_log_as_one_never_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let job = |name: &str, every: u32| {
        let path = tiny_job(dir.path(), name, "[env.task]\nepisode_s = 0.4\n");
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(
            &path,
            text.replace(
                "checkpoint_every = 2",
                &format!("checkpoint_every = {every}"),
            ),
        )
        .unwrap();
        path
    };
    let (killed, never) = (job("killed", 1), job("never", 100_000));
    let mut child = train(&killed, &runs)
        .args(["--iterations", "100000"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let csv = runs.join("killed/metrics.csv");
    while read_rows(&csv) < 6 {
        assert!(child.try_wait().unwrap().is_none(), "training exited early");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    // Wherever the kill fell (between a logged row and its checkpoint, in
    // the middle of writing one), the resume starts from the newest whole
    // checkpoint, and goes on to the same log as a run never stopped.
    let to = (read_rows(&csv) + 6).to_string();
    succeed(train(&killed, &runs).args(["--resume", "--iterations", &to]));
    succeed(train(&never, &runs).args(["--iterations", &to]));
    let (a, b) = (
        learning_columns(&runs.join("never")),
        learning_columns(&runs.join("killed")),
    );
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert_eq!(x, y, "`{name}` after a SIGKILL and a resume");
    }
}

#[test]
fn sigint_stops_training_with_a_checkpoint_it_can_resume_from() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let job = tiny_job(dir.path(), "long", "");
    let mut child = train(&job, &runs)
        .args(["--iterations", "100000"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let csv = runs.join("long/metrics.csv");
    // Wait (without a wall-clock bound on the work itself) for a few logged
    // iterations, then interrupt.
    while read_rows(&csv) < 3 {
        assert!(child.try_wait().unwrap().is_none(), "training exited early");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    // A second session of the live run is refused, naming the first, and
    // writes nothing: the log keeps one row per iteration.
    let err = fail(train(&job, &runs).arg("--resume"));
    assert!(
        err.contains("already has a live learner") && err.contains(&format!("pid {}", child.id())),
        "{err}"
    );
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(runs.join("long/checkpoints/latest.json")).unwrap(),
    )
    .unwrap();
    let at = manifest["provenance"]["iteration"].as_u64().unwrap();
    assert_eq!(
        at as usize,
        read_rows(&csv),
        "the checkpoint is the last logged iteration"
    );
    succeed(
        train(&job, &runs)
            .args(["--resume", "--iterations"])
            .arg((at + 1).to_string()),
    );
    assert_eq!(read_rows(&csv), at as usize + 1);
}

fn read_rows(csv: &Path) -> usize {
    std::fs::read_to_string(csv)
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

#[test]
fn act_prints_the_policy_on_given_observations_and_refuses_bad_rows() {
    let dir = tempfile::tempdir().unwrap();
    let job = tiny_job(dir.path(), "act", "");
    let runs = dir.path().join("runs");
    assert!(train(&job, &runs).status().unwrap().success());
    let ckpt = runs.join("act/checkpoints");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpt.join("latest.json")).unwrap()).unwrap();
    let d = manifest["spec"]["obs_dim"].as_u64().unwrap() as usize;
    let obs = dir.path().join("obs.json");
    let rows = vec![vec![0.1f32; d], vec![-0.2f32; d]];
    std::fs::write(&obs, serde_json::to_string(&rows).unwrap()).unwrap();
    // The folder stands for its latest.json.
    let out = pedigree()
        .args([
            "act".as_ref(),
            ckpt.as_os_str(),
            "--obs".as_ref(),
            obs.as_os_str(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in ["mean", "std"] {
        let m = printed[key].as_array().unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!(m[0].as_array().unwrap().len(), 12);
    }
    assert_eq!(printed["value"].as_array().unwrap().len(), 2);
    assert!(printed["std"][0][0].as_f64().unwrap() > 0.0);

    std::fs::write(
        &obs,
        serde_json::to_string(&vec![vec![0.0f32; d - 1]]).unwrap(),
    )
    .unwrap();
    let err = fail(pedigree().args([
        "act".as_ref(),
        ckpt.as_os_str(),
        "--obs".as_ref(),
        obs.as_os_str(),
    ]));
    assert!(
        err.contains(&format!(
            "row 0 has {} values, the checkpoint's spec.obs_dim is {d}",
            d - 1
        )),
        "{err}"
    );
    std::fs::write(&obs, "{\"not\": \"rows\"}").unwrap();
    let err = fail(pedigree().args([
        "act".as_ref(),
        ckpt.as_os_str(),
        "--obs".as_ref(),
        obs.as_os_str(),
    ]));
    assert!(err.contains("not a JSON array of rows of numbers"), "{err}");
}

#[test]
fn completions_man_pages_and_version_come_from_the_clap_structs() {
    let out = succeed(pedigree().arg("--version"));
    let version = String::from_utf8_lossy(&out.stdout);
    // `pedigree 0.1.0 (<git describe>)`.
    assert!(
        version.starts_with(&format!("pedigree {} (", env!("CARGO_PKG_VERSION")))
            && version.trim_end().ends_with(')'),
        "{version}"
    );
    let dir = tempfile::tempdir().unwrap();
    for shell in ["bash", "zsh", "fish"] {
        let out = succeed(pedigree().args(["completions", shell]));
        let script = String::from_utf8_lossy(&out.stdout);
        // Every subcommand, and flags of nested ones.
        for word in [
            "evolve",
            "sweep",
            "worker",
            "learn-curve",
            "dry-run",
            "envs-per-rung",
        ] {
            assert!(script.contains(word), "{shell}: no `{word}`");
        }
        if shell == "bash" {
            let path = dir.path().join("pedigree.bash");
            std::fs::write(&path, script.as_bytes()).unwrap();
            succeed(Command::new("bash").arg("-n").arg(&path));
        }
    }
    let err = fail(pedigree().args(["completions", "tcsh"]));
    assert!(err.contains("tcsh") && err.contains("bash"), "{err}");
    let man = dir.path().join("man");
    let out = succeed(pedigree().args(["man", "--out"]).arg(&man));
    assert!(String::from_utf8_lossy(&out.stdout).contains("man pages in"));
    for page in [
        "pedigree.1",
        "pedigree-evolve.1",
        "pedigree-bench-sim.1",
        "pedigree-ipc-ls.1",
    ] {
        let text =
            std::fs::read_to_string(man.join(page)).unwrap_or_else(|e| panic!("{page}: {e}"));
        assert!(text.contains(".TH"), "{page} is not a man page");
    }
    // The page of a command documents its flags.
    let evolve = std::fs::read_to_string(man.join("pedigree-evolve.1")).unwrap();
    assert!(evolve.contains("dry\\-run"), "{evolve}");
}

#[test]
fn ipc_clean_of_a_job_says_what_it_removed() {
    let out = succeed(pedigree().args(["ipc", "clean", "--job", "cli-clean-none"]));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("job cli-clean-none: removed 0 orphaned and 0 half-made service(s)"),
        "{text}"
    );
}
