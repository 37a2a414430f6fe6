//! Beyond one machine: a tiny evolution whose workers a real one-node Slurm
//! cluster places (submitted, cancelled and killed through Slurm).

mod common;
#[path = "common/slurm.rs"]
mod slurm;

use std::path::Path;
use std::time::{Duration, Instant};

use common::evolution::*;
use common::pedigree;
use serde_json::Value;

/// The array job `pedigree evolve --slurm` recorded for the run.
fn slurm_job(run: &Run) -> String {
    let path = run.run_dir().join("slurm").join("jobs.json");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok(text) = std::fs::read_to_string(&path) {
            let v: Value = serde_json::from_str(&text).unwrap();
            if let Some(id) = v.as_array().and_then(|a| a.last()) {
                return id["job_id"].as_str().unwrap().to_string();
            }
        }
        assert!(Instant::now() < deadline, "no Slurm submission recorded");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `pedigree evolve --slurm` of `run` on `cluster`, one CPU per worker.
fn evolve_on(run: &Run, cluster: &slurm::Cluster, log: &str) -> Proc {
    let conf = cluster.conf();
    run.evolve_with(
        log,
        &["--slurm", "--workers", "2", "--worker-cpus", "1"],
        &[("SLURM_CONF", conf.as_path())],
    )
}

/// Processes whose command line names `needle` (a run's unique folder).
fn processes_naming(needle: &Path) -> Vec<String> {
    let needle = needle.to_string_lossy().into_owned();
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let text = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        if text.contains(&needle) {
            found.push(format!("{}: {text}", entry.file_name().to_string_lossy()));
        }
    }
    found
}

#[test]
fn a_tiny_evolution_completes_with_workers_placed_by_slurm() {
    let _g = serial();
    let cluster = slurm::Cluster::start();
    let run = Run::new(
        "slurmrun",
        17601,
        3,
        "max_species = 3\nmax_mutations = 0",
        "",
    );
    let mut evolve = evolve_on(&run, &cluster, "evolve.log");
    let job = slurm_job(&run);
    // While it runs, `pedigree status` shows Slurm's tasks beside the workers.
    let status_text = || {
        let out = pedigree()
            .arg("status")
            .arg(run.run_dir())
            .env("SLURM_CONF", cluster.conf())
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let deadline = Instant::now() + Duration::from_secs(120);
    let seen = loop {
        let text = status_text();
        if text.contains(&format!("{job}_0")) && text.contains("RUNNING") {
            break text;
        }
        assert!(
            Instant::now() < deadline,
            "status never showed the running tasks: {text}\n{}\n{}",
            read(&evolve.log),
            cluster.logs()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(seen.contains(&format!("slurm job {job}")), "{seen}");
    assert!(seen.contains(&format!("slurm-{job}_0")), "{seen}");
    let status = evolve.wait("evolve --slurm");
    assert!(
        status.success(),
        "{}\n{}",
        read(&evolve.log),
        cluster.logs()
    );
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    assert_eq!(species(&s).len(), 3, "{s:#}");
    // Every job was done by a worker Slurm placed.
    for j in jobs(&s) {
        let w = j["worker"].as_str().unwrap_or_default();
        assert!(w.starts_with(&format!("slurm-{job}_")), "{j}");
    }
    assert!(run.run_dir().join("report").join("summary.md").exists());
    // The workers left on their own: nothing of the run stays queued.
    assert!(!cluster.queue().contains(&job), "{}", cluster.queue());
    let log = read(
        &run.run_dir()
            .join("logs")
            .join(format!("slurm-{job}_0.log")),
    );
    assert!(log.contains(&format!("worker slurm-{job}_0")), "{log}");
}

#[test]
fn scancel_of_one_task_mid_job_requeues_its_job_and_the_run_completes() {
    let _g = serial();
    let cluster = slurm::Cluster::start();
    let run = Run::new(
        "slurmkill",
        17602,
        300,
        "max_species = 2\nmax_mutations = 0",
        "",
    );
    let mut evolve = evolve_on(&run, &cluster, "evolve.log");
    let job = slurm_job(&run);
    let victim = format!("slurm-{job}_0");
    let leased = run.wait_for_lease(&victim);
    // Well into the job: a progress message has arrived.
    run.wait_for("progress from the victim", |s| {
        jobs(s)
            .iter()
            .any(|j| j["id"] == leased && j["state"] == "leased")
    });
    std::thread::sleep(Duration::from_secs(2));
    let out = cluster
        .command("scancel")
        .arg(format!("{job}_0"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let status = evolve.wait("evolve --slurm");
    assert!(
        status.success(),
        "{}\n{}",
        read(&evolve.log),
        cluster.logs()
    );
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    let redone = jobs(&s).iter().find(|j| j["id"] == leased).unwrap();
    assert_eq!(redone["state"], "done", "{s:#}\n{}", read(&evolve.log));
    assert_eq!(redone["worker"], format!("slurm-{job}_1"), "{s:#}");
    assert!(redone["attempt"].as_i64().unwrap() >= 2, "{s:#}");
}

#[test]
fn cancelling_the_run_leaves_no_slurm_job_and_no_process_behind() {
    let _g = serial();
    let cluster = slurm::Cluster::start();
    let run = Run::new(
        "slurmstop",
        17603,
        400,
        "max_species = 3\nmax_mutations = 0",
        "",
    );
    let mut evolve = evolve_on(&run, &cluster, "evolve.log");
    let job = slurm_job(&run);
    run.wait_for_lease(&format!("slurm-{job}_0"));
    run.wait_for_lease(&format!("slurm-{job}_1"));
    std::thread::sleep(Duration::from_secs(1));
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(evolve.child.id() as libc::pid_t, libc::SIGTERM) };
    evolve.wait("evolve --slurm after SIGTERM");
    let s = run.status().unwrap();
    assert_eq!(s["complete"], false, "{s:#}");
    // The workers gave their jobs back: none is leased, none failed.
    for j in jobs(&s) {
        assert_ne!(j["state"], "leased", "{s:#}");
        assert!(j["failures"].as_array().unwrap().is_empty(), "{s:#}");
    }
    assert_eq!(cluster.queue().trim(), "", "Slurm still has jobs");
    let left = processes_naming(&run.run_dir());
    assert!(left.is_empty(), "processes left behind: {left:#?}");
    let log = read(&evolve.log);
    assert!(log.contains("stopping"), "{log}");
}
