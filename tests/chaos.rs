//! A chaos soak: a real evolution (`pedigree evolve`, restarted whenever it
//! exits, as a supervisor would) while its processes are killed with
//! SIGKILL at random moments — manager, workers, launchers, learners, sim
//! and expert actors, evaluations — and some are stopped with SIGSTOP for
//! longer than a lease, then continued. Then the invariants: the run
//! completes, `pedigree verify` finds the store, pedigree, jobs, blobs and
//! checkpoints whole and the species the ones the store's event log says
//! joined, and no process and no iceoryx2 service of the run is left.
//!
//! The short version runs in the suite; `tests/bench/chaos.sh MINUTES`
//! runs the long one (`PEDIGREE_CHAOS_MINUTES`, `--ignored`).

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::pedigree;
use rand::{Rng, SeedableRng};
use serde_json::Value;

/// The roles a process of the run has: its `pedigree` subcommand.
const ROLES: &[&str] = &[
    "manager", "worker", "launch", "learn", "sim", "expert", "eval",
];

/// The roles whose processes live for seconds only.
const SHORT_LIVED: &[&str] = &["expert", "eval"];

/// The run's generation limit.
const MAX_GENERATIONS: u32 = 3;

struct Soak {
    /// How long processes are killed.
    kill_for: Duration,
    /// The run's species limit.
    max_species: usize,
    /// Learner iterations a job.
    iterations: u64,
    port: u16,
    seed: u64,
}

/// What the soak did and found.
#[derive(Default)]
struct Tally {
    kills: BTreeMap<String, usize>,
    stops: BTreeMap<String, usize>,
    evolve_starts: usize,
}

fn config(dir: &Path, s: &Soak) -> PathBuf {
    let path = dir.join("chaos.toml");
    let limits = format!("max_species = {}\nmax_mutations = 1", s.max_species);
    let tiny = common::evolution::Tiny {
        name: "chaos",
        seed: 3,
        port: s.port,
        iterations: s.iterations,
        limits: &limits,
        extra: "workers = 2",
        max_generations: MAX_GENERATIONS,
        lease_s: 4.0,
        // Kills fail attempts; the run must still finish every job.
        max_attempts: 50,
        checkpoint_every: 50,
    };
    std::fs::write(&path, tiny.toml()).unwrap();
    path
}

/// Live processes of the run under `root` (whose command line names it or
/// one of its jobs), as (pid, role).
fn processes(root: &Path) -> Vec<(i32, String)> {
    let root = root.display().to_string();
    common::live_processes(|args| {
        args.len() > 1
            && args
                .iter()
                .any(|a| a.contains(&root) || a.starts_with("chaos-j"))
    })
    .into_iter()
    .map(|(pid, mut args)| (pid, args.swap_remove(1)))
    .collect()
}

fn signal(pid: i32, sig: libc::c_int) {
    // SAFETY: plain kill(2) on a pid we listed.
    unsafe {
        libc::kill(pid, sig);
    }
}

fn status(run_dir: &Path) -> Option<Value> {
    let out = pedigree()
        .arg("status")
        .arg(run_dir)
        .arg("--json")
        .output()
        .ok()?;
    serde_json::from_slice(&out.stdout).ok()
}

fn start_evolve(cfg: &Path, out: &Path, log: &Path) -> Child {
    let f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .unwrap();
    pedigree()
        .arg("evolve")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .stdin(Stdio::null())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap()
}

fn soak(s: Soak) {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let cfg = config(root, &s);
    let out = root.join("runs");
    let run_dir = out.join("chaos");
    let log = root.join("evolve.log");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.seed);
    let mut tally = Tally::default();
    let complete = |d: &Path| status(d).is_some_and(|v| v["complete"] == true);
    let mut evolve = start_evolve(&cfg, &out, &log);
    tally.evolve_starts += 1;
    let start = Instant::now();
    let deadline = start + s.kill_for + Duration::from_secs(900);
    let mut next_pick = start;
    let mut seen = std::collections::HashSet::new();
    let mut ambush: Vec<(Instant, i32, String)> = Vec::new();
    loop {
        // A supervisor: start the same command again whenever it exits.
        if let Some(st) = evolve.try_wait().unwrap() {
            if st.success() && complete(&run_dir) {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "the run did not complete; log:\n{}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
            // Its processes must be gone before the next start.
            let t = Instant::now();
            while processes(root)
                .iter()
                .any(|(_, r)| r == "manager" || r == "worker")
                && t.elapsed() < Duration::from_secs(30)
            {
                std::thread::sleep(Duration::from_millis(200));
            }
            evolve = start_evolve(&cfg, &out, &log);
            tally.evolve_starts += 1;
        }
        std::thread::sleep(Duration::from_millis(100));
        let now = Instant::now();
        let running = processes(root);
        // Experts and evaluations live for seconds, and late in the run
        // (children and scores come after their parents), often after the
        // kill window: each one is marked when it first shows up, until the
        // run completes, and half of them are killed within 0.6 s.
        for (pid, role) in &running {
            if SHORT_LIVED.contains(&role.as_str()) && seen.insert(*pid) && rng.random_bool(0.5) {
                let at = now + Duration::from_millis(rng.random_range(0..600));
                ambush.push((at, *pid, role.clone()));
            }
        }
        let due: Vec<_> = ambush.iter().filter(|a| a.0 <= now).cloned().collect();
        ambush.retain(|a| a.0 > now);
        for (_, pid, role) in due {
            if running.contains(&(pid, role.clone())) {
                signal(pid, libc::SIGKILL);
                *tally.kills.entry(role).or_default() += 1;
            }
        }
        if now < next_pick || start.elapsed() >= s.kill_for {
            continue;
        }
        next_pick = now + Duration::from_millis(rng.random_range(1500..5000));
        // A role first, then one of its processes.
        let mut by_role: BTreeMap<String, Vec<i32>> = BTreeMap::new();
        for (pid, role) in running {
            if ROLES.contains(&role.as_str()) {
                by_role.entry(role).or_default().push(pid);
            }
        }
        if by_role.is_empty() {
            continue;
        }
        let (role, pids) = by_role
            .iter()
            .nth(rng.random_range(0..by_role.len()))
            .unwrap();
        let (role, pid) = (role.clone(), pids[rng.random_range(0..pids.len())]);
        if rng.random_bool(0.15) {
            // Frozen past its lease (4 s), then thawed.
            signal(pid, libc::SIGSTOP);
            std::thread::sleep(Duration::from_secs(6));
            signal(pid, libc::SIGCONT);
            *tally.stops.entry(role).or_default() += 1;
        } else {
            signal(pid, libc::SIGKILL);
            *tally.kills.entry(role).or_default() += 1;
        }
    }
    let took = start.elapsed();
    // No process of the run is left.
    let t = Instant::now();
    let mut left = processes(root);
    while !left.is_empty() && t.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(200));
        left = processes(root);
    }
    assert!(left.is_empty(), "processes of the run left: {left:?}");

    let st = status(&run_dir).unwrap();
    let verify = pedigree().arg("verify").arg(&run_dir).output().unwrap();
    let verify_text = String::from_utf8_lossy(&verify.stdout).into_owned();
    // No iceoryx2 service of any job attempt is left.
    let mut services = Vec::new();
    for j in st["jobs"].as_array().unwrap() {
        for a in 1..=j["attempt"].as_u64().unwrap_or(0) {
            let job = format!("chaos-j{}a{a}", j["id"]);
            let o = pedigree()
                .args(["ipc", "ls", "--job", &job])
                .output()
                .unwrap();
            services.extend(
                String::from_utf8_lossy(&o.stdout)
                    .lines()
                    .map(|l| format!("{job}: {l}")),
            );
        }
    }
    let species: BTreeSet<String> = st["species"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["name"].as_str().unwrap().to_string())
        .collect();
    let jobs = st["jobs"].as_array().unwrap();
    let failed: Vec<&Value> = jobs.iter().filter(|j| j["state"] == "failed").collect();
    let wasted: usize = jobs
        .iter()
        .map(|j| j["failures"].as_array().map_or(0, |f| f.len()))
        .sum();

    eprintln!(
        "chaos soak: {:.0} s of kills, {:.0} s in all, {} evolve start(s)",
        s.kill_for.as_secs_f64(),
        took.as_secs_f64(),
        tally.evolve_starts
    );
    eprintln!("| role | SIGKILL | SIGSTOP past a lease |\n| --- | --- | --- |");
    for r in ROLES {
        eprintln!(
            "| {r} | {} | {} |",
            tally.kills.get(*r).unwrap_or(&0),
            tally.stops.get(*r).unwrap_or(&0)
        );
    }
    eprintln!(
        "species {}, jobs {}, failed attempts {wasted}, jobs failed for good {}, iceoryx2 services left {}",
        species.len(),
        jobs.len(),
        failed.len(),
        services.len()
    );
    eprint!("{verify_text}");

    assert_eq!(st["complete"], true, "{st:#}");
    assert!(verify.status.success(), "{verify_text}");
    assert!(failed.is_empty(), "jobs failed for good: {failed:#?}");
    assert!(services.is_empty(), "iceoryx2 services left: {services:#?}");
    // Complete means a limit was reached: the species cap, or (timing
    // decides which mutant is admitted and so which pairs breed) the
    // generation cap.
    let oldest = st["species"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|x| x["generation"].as_u64())
        .max()
        .unwrap_or(0);
    assert!(
        species.len() == s.max_species || oldest == u64::from(MAX_GENERATIONS),
        "complete with {} species of at most generation {oldest}: {st:#}",
        species.len()
    );
}

#[test]
fn a_short_chaos_soak_completes_and_loses_nothing() {
    soak(Soak {
        kill_for: Duration::from_secs(75),
        max_species: 3,
        iterations: 600,
        port: 17520,
        seed: 1,
    });
}

#[test]
#[ignore = "minutes long: tests/bench/chaos.sh MINUTES"]
fn a_long_chaos_soak_completes_and_loses_nothing() {
    let minutes: f64 = std::env::var("PEDIGREE_CHAOS_MINUTES")
        .ok()
        .and_then(|m| m.parse().ok())
        .unwrap_or(10.0);
    soak(Soak {
        kill_for: Duration::from_secs_f64(minutes * 60.0),
        max_species: 8,
        iterations: 2000,
        port: 17521,
        seed: std::env::var("PEDIGREE_CHAOS_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(7),
    });
}
