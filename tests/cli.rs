//! End-to-end tests of the `pedigree` binary: each spawns the real process.

use std::path::Path;
use std::process::Command;

fn pedigree() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pedigree"))
}

/// Runs `cmd`, asserts that it succeeded (showing its stderr if not) and
/// returns its output.
fn succeed(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `cmd`, asserts that it failed and returns its stderr.
fn fail(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(!out.status.success(), "expected failure");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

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
