//! Beyond one machine: a tiny evolution whose workers a real one-node Slurm
//! cluster places (submitted, cancelled and killed through Slurm, resumed
//! after its evolve was killed), and one whose manager and workers are hosts
//! of their own in network namespaces (an impaired link, a cut link, blob
//! transfer rates).

mod common;
#[path = "common/netns.rs"]
mod netns;
#[path = "common/slurm.rs"]
mod slurm;

use std::path::Path;
use std::time::{Duration, Instant};

use common::evolution::*;
use common::pedigree;

/// The array job `pedigree evolve --slurm` recorded for the run.
fn slurm_job(run: &Run) -> String {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let recorded = pedigree_runtime::slurm::submissions(&run.run_dir());
        if let Some(s) = recorded.ok().and_then(|mut all| all.pop()) {
            return s.job_id;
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

/// A one-node Slurm cluster, a tiny evolution of `species` species with
/// `iterations` per job under `pedigree evolve --slurm`, and its array job.
fn on_slurm(
    name: &str,
    port: u16,
    iterations: u64,
    species: usize,
) -> (slurm::Cluster, Run, Proc, String) {
    let cluster = slurm::Cluster::start();
    let limits = format!("max_species = {species}\nmax_mutations = 0");
    let run = Run::new(name, port, iterations, &limits, "");
    let evolve = evolve_on(&run, &cluster, "evolve.log");
    let job = slurm_job(&run);
    (cluster, run, evolve, job)
}

/// Processes whose command line names `needle` (a run's unique folder).
fn processes_naming(needle: &Path) -> Vec<String> {
    let needle = needle.to_string_lossy().into_owned();
    common::live_processes(|args| args.iter().any(|a| a.contains(&needle)))
        .into_iter()
        .map(|(pid, args)| format!("{pid}: {}", args.join(" ")))
        .collect()
}

#[test]
fn a_tiny_evolution_completes_with_workers_placed_by_slurm() {
    let _g = serial();
    let (cluster, run, mut evolve, job) = on_slurm("slurmrun", 17601, 3, 3);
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
    let (cluster, run, mut evolve, job) = on_slurm("slurmkill", 17602, 300, 2);
    let victim = format!("slurm-{job}_0");
    let leased = run.wait_for_lease(&victim);
    // Into the job (its 300 iterations take longer than this).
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
    let (cluster, run, mut evolve, job) = on_slurm("slurmstop", 17603, 400, 3);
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

#[test]
fn a_killed_evolve_s_array_is_cancelled_when_the_run_resumes() {
    let _g = serial();
    let (cluster, run, mut evolve, job) = on_slurm("slurmresume", 17605, 400, 2);
    run.wait_for_lease(&format!("slurm-{job}_0"));
    // SIGKILL: the evolve cannot scancel its array, whose workers go on.
    evolve.kill9();
    assert!(cluster.queue().contains(&job), "{}", cluster.queue());
    let mut resumed = evolve_on(&run, &cluster, "evolve2.log");
    let status = resumed.wait("the resumed evolve --slurm");
    let log = read(&resumed.log);
    assert!(status.success(), "{log}\n{}", cluster.logs());
    assert!(log.contains(&format!("cancelled Slurm job {job}")), "{log}");
    let recorded = pedigree_runtime::slurm::submissions(&run.run_dir()).unwrap();
    assert_eq!(recorded.len(), 2, "{recorded:?}");
    let new_job = &recorded[1].job_id;
    assert_ne!(new_job, &job);
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    // Only the resumed evolve's workers finished jobs: the killed one's
    // array was cancelled before they could take any.
    for j in jobs(&s) {
        let w = j["worker"].as_str().unwrap_or_default();
        assert!(w.starts_with(&format!("slurm-{new_job}_")), "{j}");
    }
    assert_eq!(cluster.queue().trim(), "", "Slurm still has jobs");
}

/// A `pedigree` process in namespace `ns`, logging to the run's `log`.
fn spawn_in(hosts: &netns::Hosts, ns: &str, args: &[&str], log: &Path) -> Proc {
    let mut cmd = hosts.command(ns, Path::new(env!("CARGO_BIN_EXE_pedigree")));
    cmd.args(args);
    spawn_command(cmd, log)
}

/// The run's manager on its own host, listening on every address.
fn manager_host(run: &Run, hosts: &netns::Hosts) -> Proc {
    let out = run.out();
    let listen = format!("tls/0.0.0.0:{}", run.port);
    spawn_in(
        hosts,
        &hosts.manager,
        &[
            "manager",
            run.config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--listen",
            &listen,
        ],
        &run.dir.path().join("manager.log"),
    )
}

/// Worker `h<i>` on host `i`, dialling the manager's address on its link
/// with the run's credentials (waited for: the manager makes them).
fn worker_host(run: &Run, hosts: &netns::Hosts, i: usize) -> Proc {
    worker_host_with(run, hosts, i, &[])
}

/// [`worker_host`] with `extra` worker arguments.
fn worker_host_with(run: &Run, hosts: &netns::Hosts, i: usize, extra: &[&str]) -> Proc {
    let creds = run.worker_credentials();
    let id = format!("h{i}");
    let connect = format!("tls/{}:{}", hosts.manager_address(i), run.port);
    let dir = run.worker_dir(&id);
    spawn_in(
        hosts,
        &hosts.workers[i],
        &[
            "worker",
            "--run",
            &run.name,
            "--connect",
            &connect,
            "--credentials",
            creds.to_str().unwrap(),
            "--id",
            &id,
            "--dir",
            dir.to_str().unwrap(),
            "--progress-s",
            "0.5",
        ]
        .into_iter()
        .chain(extra.iter().copied())
        .collect::<Vec<_>>(),
        &run.dir.path().join(format!("worker-{id}.log")),
    )
}

/// The blob transfers a worker's log reports: (verb, MB, MB/s).
fn transfers(log: &str) -> Vec<(String, f64, f64)> {
    log.lines()
        .filter_map(|l| {
            let (_, rest) = l.split_once(": ")?;
            let verb = rest.split_whitespace().next()?;
            if verb != "fetched" && verb != "uploaded" {
                return None;
            }
            let mb = rest.split_once('(')?.1.split_once(" MB)")?.0.parse().ok()?;
            let rate = rest
                .rsplit_once(": ")?
                .1
                .strip_suffix(" MB/s")?
                .parse()
                .ok()?;
            Some((verb.to_string(), mb, rate))
        })
        .collect()
}

#[test]
fn an_evolution_completes_across_three_hosts_over_an_impaired_link() {
    let _g = serial();
    let hosts = netns::Hosts::new("a", 2);
    let impairment = hosts.impair(0, 20, 2.0);
    eprintln!("h0's link: {impairment}");
    let run = Run::new(
        "netimpair",
        17611,
        3,
        "max_species = 3\nmax_mutations = 0",
        "",
    );
    let mut manager = manager_host(&run, &hosts);
    let mut w0 = worker_host(&run, &hosts, 0);
    // The impaired host first: its handshake is slow, and the clean one
    // could otherwise finish all three tiny jobs before it claims any.
    run.wait_for("h0 to take a job", |s| {
        jobs(s).iter().any(|j| j["worker"] == "h0")
    });
    let mut w1 = worker_host(&run, &hosts, 1);
    assert!(
        manager.wait("the manager").success(),
        "{}\n{}\n{}",
        read(&manager.log),
        read(&w0.log),
        read(&w1.log)
    );
    assert!(w0.wait("h0").success(), "{}", read(&w0.log));
    assert!(w1.wait("h1").success(), "{}", read(&w1.log));
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    assert_eq!(species(&s).len(), 3, "{s:#}");
    let by: std::collections::BTreeSet<&str> = jobs(&s)
        .iter()
        .filter_map(|j| j["worker"].as_str())
        .collect();
    assert_eq!(by, ["h0", "h1"].into(), "both hosts worked: {s:#}");
    for (i, log) in [read(&w0.log), read(&w1.log)].iter().enumerate() {
        let t = transfers(log);
        assert!(!t.is_empty(), "h{i} moved no blob: {log}");
        for (verb, mb, rate) in t {
            let link = if i == 0 { "impaired" } else { "clean" };
            eprintln!(
                "h{i} ({}, {link} link): {verb} {mb:.3} MB at {rate:.2} MB/s",
                hosts.worker_address(i)
            );
        }
    }
}

#[test]
fn a_cut_link_ends_the_lease_requeues_the_job_and_the_late_result_is_refused() {
    let _g = serial();
    let hosts = netns::Hosts::new("b", 2);
    // Two specialists and their child. h1 does two jobs and leaves, so the
    // child waits for h0 and the run cannot end before the cut-off worker
    // is back: its late result is always heard (CI once saw a slow run end
    // while h0 was still reconnecting, and h0 waited for a manager gone).
    let run = Run::new(
        "netcut",
        17612,
        300,
        "max_species = 3\nmax_mutations = 0",
        "",
    );
    let mut manager = manager_host(&run, &hosts);
    let mut w0 = worker_host(&run, &hosts, 0);
    let victim = run.wait_for_lease("h0");
    std::thread::sleep(Duration::from_secs(1));
    hosts.set_link(0, false);
    let cut = Instant::now();
    let mut w1 = worker_host_with(&run, &hosts, 1, &["--max-jobs", "2"]);
    // No progress gets through for longer than lease_s (5 s): the lease
    // ends and the job goes to the other host as attempt 2.
    run.wait_for("attempt 2 on h1", |s| {
        jobs(s)
            .iter()
            .any(|j| j["id"] == victim && j["attempt"] == 2 && j["worker"] == "h1")
    });
    // A cut longer than zenoh's lease (10 s) on every machine alike: both
    // ends drop the transport, and h0 must reconnect.
    std::thread::sleep(Duration::from_secs(13).saturating_sub(cut.elapsed()));
    hosts.set_link(0, true);
    assert!(w1.wait("h1").success(), "{}", read(&w1.log));
    assert!(
        manager.wait("the manager").success(),
        "{}\n{}",
        read(&manager.log),
        read(&w0.log)
    );
    assert!(w0.wait("h0").success(), "{}", read(&w0.log));
    // What the cut-off worker went through, for the record.
    for l in read(&w0.log).lines().filter(|l| {
        [
            "zenoh session",
            "answered after",
            "lost the manager",
            "refused",
            "attempt",
        ]
        .iter()
        .any(|w| l.contains(w))
    }) {
        eprintln!("  {l}");
    }
    run.assert_late_result_refused(&w0, victim, "h1", 3);
    let s = run.status().unwrap();
    let child = jobs(&s).iter().find(|j| j["kind"] == "child");
    assert_eq!(child.map(|j| &j["worker"]), Some(&"h0".into()), "{s:#}");
}

/// What a stranger on the network tries against the manager at ADDR PORT:
/// garbage over plain TCP, 200 TLS handshakes begun and never finished
/// (held open until killed), and a flood of connections bounded in count
/// and time. Prints one JSON line of what got through.
const STRANGER: &str = r#"
import json, os, socket, sys, time
addr, port = sys.argv[1], int(sys.argv[2])
def connect():
    return socket.create_connection((addr, port), timeout=5)
# The manager may not be listening yet: the stranger starts with it.
t0 = time.time()
while True:
    try:
        connect().close()
        break
    except OSError:
        if time.time() - t0 > 60:
            raise
        time.sleep(0.2)
garbage = 0
for _ in range(20):
    s = connect()
    # The manager may hang up before all 4 KB are in: that is its answer.
    try:
        s.sendall(os.urandom(4096))
        s.settimeout(2)
        s.recv(64)
    except OSError:
        pass
    s.close()
    garbage += 1
held = []
for _ in range(200):
    s = connect()
    # A TLS record header announcing a 512-byte ClientHello, and 6 of its bytes.
    try:
        s.sendall(bytes([0x16, 3, 1, 2, 0, 1, 0, 1, 0xfc, 3, 3]))
    except OSError:
        pass
    held.append(s)
print(json.dumps({"flood": "started"}), flush=True)
flood_ok = flood_refused = 0
t0 = time.time()
while flood_ok + flood_refused < 2000 and time.time() - t0 < 20:
    try:
        connect().close()
        flood_ok += 1
    except OSError:
        flood_refused += 1
print(json.dumps({"garbage": garbage, "held": len(held), "flood_ok": flood_ok,
                  "flood_refused": flood_refused, "flood_s": round(time.time() - t0, 2)}), flush=True)
time.sleep(600)
"#;

#[test]
fn strangers_on_another_host_are_refused_while_the_real_worker_is_served() {
    let _g = serial();
    // h1 is the stranger's host; h2 another stranger's, for the foreign
    // CA's worker (below).
    let hosts = netns::Hosts::new("s", 3);
    let run = Run::new(
        "netstranger",
        17613,
        3,
        "max_species = 3\nmax_mutations = 0",
        "",
    );
    let started = Instant::now();
    let mut manager = manager_host(&run, &hosts);
    let creds = run.worker_credentials();
    // The stranger's host is h1's: it dials the manager's side of that link.
    let (ns, target) = (&hosts.workers[1], hosts.manager_address(1));
    let port = run.port.to_string();
    let stranger_log = run.dir.path().join("stranger.log");
    let mut stranger = hosts
        .command(ns, Path::new("python3"))
        .args(["-c", STRANGER, &target, &port])
        .stdout(std::fs::File::create(&stranger_log).unwrap())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .unwrap();
    let mut w0 = worker_host(&run, &hosts, 0);
    // A real worker that first dials the manager while the flood is on.
    let flooding = Instant::now();
    while !read(&stranger_log).contains("\"flood\"") {
        assert!(
            flooding.elapsed() < Duration::from_secs(120),
            "the stranger never began its flood: {}",
            read(&stranger_log)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let late_log = run.dir.path().join("late-worker.log");
    let late_dir = run.dir.path().join("late-worker");
    let mut late = spawn_in(
        &hosts,
        &hosts.workers[0],
        &[
            "worker",
            "--run",
            &run.name,
            "--connect",
            &format!("tls/{}:{port}", hosts.manager_address(0)),
            "--id",
            "late",
            "--dir",
            &late_dir.display().to_string(),
            "--credentials",
            &creds.display().to_string(),
            "--manager-timeout-s",
            "30",
        ],
        &late_log,
    );
    // Workers that are not the run's: from the stranger's host, one
    // without TLS and one with the run's own worker certificate, stolen,
    // under the live worker's id; from a host of its own, one with another
    // CA's certificate (same names, same layout). From the stranger's host
    // the door would keep that one out while the address's slots are full
    // of the 200 held handshakes (10 s), and a run on a fast machine is
    // over before they free, so zenoh would never hear its certificate.
    let (foreign_ns, foreign_target) = (&hosts.workers[2], hosts.manager_address(2));
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let foreign = run.dir.path().join("foreign-certs");
    common::succeed(
        std::process::Command::new(root.join("launch/make-certs"))
            .arg(&foreign)
            .arg(&foreign_target),
    );
    let stranger_worker = |ns: &str, id: &str, endpoint: String, creds: Option<&Path>| {
        let mut args = vec![
            "worker".to_string(),
            "--run".into(),
            run.name.clone(),
            "--connect".into(),
            endpoint,
            "--id".into(),
            id.into(),
            "--dir".into(),
            run.dir
                .path()
                .join(format!("stranger-{id}"))
                .display()
                .to_string(),
            "--manager-timeout-s".into(),
            "20".into(),
        ];
        if let Some(c) = creds {
            args.extend(["--credentials".into(), c.display().to_string()]);
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let log = run
            .dir
            .path()
            .join(format!("stranger-{id}-{}.log", args.len()));
        spawn_in(&hosts, ns, &args, &log)
    };
    let mut plain = stranger_worker(ns, "plain", format!("tcp/{target}:{port}"), None);
    let mut forged = stranger_worker(
        foreign_ns,
        "forged",
        format!("tls/{foreign_target}:{port}"),
        Some(&foreign),
    );
    let mut stolen = stranger_worker(ns, "h0", format!("tls/{target}:{port}"), Some(&creds));
    assert!(
        manager.wait("the manager").success(),
        "{}\n{}",
        read(&manager.log),
        read(&w0.log)
    );
    let wall = started.elapsed();
    assert!(w0.wait("h0").success(), "{}", read(&w0.log));
    for (what, p) in [("no TLS", &mut plain), ("another CA", &mut forged)] {
        assert!(!p.wait(what).success(), "{what}: {}", read(&p.log));
        assert!(
            read(&p.log).contains("no manager"),
            "{what}: {}",
            read(&p.log)
        );
    }
    // The stolen certificate is the run's: the manager cannot tell it from
    // a worker, but its session holds leases of its own, so the live
    // worker's are never its to report or give back.
    stolen.wait("the stolen certificate's worker");
    let _ = stranger.kill();
    let _ = stranger.wait();
    let tried = std::fs::read_to_string(&stranger_log).unwrap();
    let tried: serde_json::Value = serde_json::from_str(tried.lines().last().unwrap_or_default())
        .unwrap_or_else(|e| panic!("the stranger script printed no summary ({e}): {tried}"));
    assert_eq!(tried["held"], 200, "{tried}");
    assert_eq!(tried["garbage"], 20, "{tried}");
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    assert_eq!(species(&s).len(), 3, "{s:#}");
    assert!(
        jobs(&s)
            .iter()
            .all(|j| j["state"] == "done" && j["attempt"] == 1),
        "every job done once, none retried: {s:#}"
    );
    // The stranger's address said once, the rest counted: thousands of
    // refused connections make a handful of lines. The front door names
    // the stranger's host; what passes it with a TLS hello and fails
    // zenoh's mutual TLS (the foreign CA's worker, whose alert says it
    // does not know the manager's CA) zenoh reports without an address.
    let said = read(&manager.log);
    let refusals: Vec<&str> = said.lines().filter(|l| l.contains("refused")).collect();
    let stranger_host = format!("refused a connection from {}:", hosts.worker_address(1));
    assert!(
        refusals.iter().any(|l| l.contains(&stranger_host)),
        "{stranger_host}: {said}"
    );
    assert!(
        refusals
            .iter()
            .any(|l| l.contains("refused a connection: a certificate of another CA")),
        "the foreign CA's worker: {said}"
    );
    assert!(refusals.len() <= 12, "not rate-limited: {said}");
    // Strangers wait at the door, not in zenoh's queue: a worker that
    // first dials mid-flood gets in.
    assert!(
        late.wait("the worker that dialled during the flood")
            .success(),
        "{}",
        read(&late_log)
    );
    let late_said = read(&late_log);
    let reached = late_said
        .lines()
        .find(|l| {
            l.contains("answered after") || l.contains("complete") || l.contains("claimed in")
        })
        .unwrap_or("nothing")
        .to_string();
    let claims = claim_ms(&read(&w0.log));
    assert!(!claims.is_empty(), "{}", read(&w0.log));
    eprintln!(
        "strangers: {tried}; the run completed in {:.1} s with 200 handshakes held open; h0's claims took {claims:.1?} ms; a worker that dialled during the flood: {reached}",
        wall.as_secs_f64()
    );
    for line in refusals {
        eprintln!("  {line}");
    }
    for (verb, mb, rate) in transfers(&read(&w0.log)) {
        eprintln!("h0 under strangers: {verb} {mb:.3} MB at {rate:.2} MB/s");
    }
}

/// How long each of a worker's claims took, ms, by its log.
fn claim_ms(log: &str) -> Vec<f64> {
    log.lines()
        .filter_map(|l| {
            l.split_once("(claimed in ")?
                .1
                .split_once(" ms)")?
                .0
                .parse()
                .ok()
        })
        .collect()
}

/// The checkpoint bundles (≥ 0.1 MB) a worker's log says it moved: (MB,
/// MB/s) each.
fn bundle_rates(log: &str) -> Vec<(f64, f64)> {
    transfers(log)
        .into_iter()
        .filter(|(_, mb, _)| *mb >= 0.1)
        .map(|(_, mb, rate)| (mb, rate))
        .collect()
}

/// Benchmark (`cargo test --release -p pedigree --test cluster -- --ignored
/// blob_transfer --nocapture`): the MB/s of checkpoint bundles of the
/// paper's network size ([512, 256, 128]) between two hosts, over a clean
/// veth link and an impaired one, against loopback inside one namespace in
/// the same run (the yardstick).
#[test]
#[ignore]
fn blob_transfer_between_hosts_is_measured() {
    let _g = serial();
    let hosts = netns::Hosts::new("c", 2);
    let impairment = hosts.impair(1, 20, 2.0);
    let mut rows = Vec::new();
    for (k, (link, worker_ns, connect)) in [
        ("loopback", hosts.manager.clone(), "127.0.0.1".to_string()),
        (
            "clean veth",
            hosts.workers[0].clone(),
            hosts.manager_address(0),
        ),
        (
            "impaired veth",
            hosts.workers[1].clone(),
            hosts.manager_address(1),
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let run = Run::new(
            &format!("blobs{k}"),
            17620 + k as u16,
            1,
            "max_species = 3\nmax_mutations = 0",
            "",
        );
        let text = read(&run.config).replace(
            "actor_hidden = [16]\ncritic_hidden = [16]",
            "actor_hidden = [512, 256, 128]\ncritic_hidden = [512, 256, 128]",
        );
        std::fs::write(&run.config, text).unwrap();
        let mut manager = manager_host(&run, &hosts);
        let creds = run.worker_credentials();
        let dir = run.worker_dir("b");
        let endpoint = format!("tls/{connect}:{}", run.port);
        let mut worker = spawn_in(
            &hosts,
            &worker_ns,
            &[
                "worker",
                "--run",
                &run.name,
                "--connect",
                &endpoint,
                "--credentials",
                creds.to_str().unwrap(),
                "--id",
                "b",
                "--dir",
                dir.to_str().unwrap(),
            ],
            &run.dir.path().join("worker.log"),
        );
        assert!(
            manager.wait("the manager").success(),
            "{}",
            read(&manager.log)
        );
        assert!(worker.wait("the worker").success(), "{}", read(&worker.log));
        let mut rates = bundle_rates(&read(&worker.log));
        assert!(!rates.is_empty(), "no bundle moved: {}", read(&worker.log));
        rates.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (mb, median) = rates[rates.len() / 2];
        rows.push((link, rates.len(), mb, median));
    }
    let yardstick = rows[0].3;
    eprintln!("checkpoint bundles ([512, 256, 128] actor and critic) between hosts; impaired = {impairment}");
    eprintln!(
        "{:<14} {:>8} {:>8} {:>14} {:>12}",
        "link", "bundles", "MB", "median MB/s", "÷ loopback"
    );
    for (link, n, mb, median) in rows {
        eprintln!(
            "{link:<14} {n:>8} {mb:>8.2} {median:>14.2} {:>12.3}",
            median / yardstick
        );
    }
}

#[test]
fn learners_that_may_use_cuda_run_on_the_cpu_where_there_is_no_gpu() {
    let _g = serial();
    let run = Run::new("nogpu", 17630, 3, "max_species = 2\nmax_mutations = 0", "");
    let text = read(&run.config).replace(
        "max_attempts = 2",
        "max_attempts = 2\nlearner_device = \"auto\"",
    );
    std::fs::write(&run.config, text).unwrap();
    let mut evolve = run.evolve("evolve.log");
    assert!(evolve.wait("evolve").success(), "{}", read(&evolve.log));
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    // Said plainly, not crashed on (a GPU host learns on CUDA instead).
    let log = read(&run.run_dir().join("logs").join("worker-w0.log"));
    assert_eq!(
        declared_cuda_devices(&run) == 0,
        log.contains("no CUDA device is visible, so learners run on the CPU"),
        "{log}"
    );
}

/// The CUDA devices worker w0 declared (read from its log line).
fn declared_cuda_devices(run: &Run) -> u32 {
    let log = read(&run.run_dir().join("logs").join("worker-w0.log"));
    log.split(" CUDA devices")
        .next()
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no resources line: {log}"))
}

/// Takes off what `cargo test` adds to a test's environment, so a cargo
/// build the test starts sees the environment `launch/setup` built in (and
/// reuses that build instead of compiling again).
fn outside_cargo(cmd: &mut std::process::Command) {
    for (name, _) in std::env::vars_os() {
        let n = name.to_string_lossy();
        // OUT_DIR (this crate has a build script) is read by ring's.
        let own = n == "CARGO"
            || n == "OUT_DIR"
            || n == "RUST_RECURSION_COUNT"
            || n.starts_with("RUSTUP_TOOLCHAIN")
            || (n.starts_with("CARGO_") && n != "CARGO_HOME" && n != "CARGO_TARGET_DIR");
        if own {
            cmd.env_remove(&name);
        }
    }
    // cargo puts the build's and the toolchain's library folders first.
    if let Some(path) = std::env::var_os("LD_LIBRARY_PATH") {
        let kept: Vec<_> = std::env::split_paths(&path)
            .filter(|p| {
                let s = p.to_string_lossy();
                !(s.contains("/rustlib/")
                    || s.contains("/.rustup/toolchains/")
                    || p.ends_with("release")
                    || p.ends_with("release/deps"))
            })
            .collect();
        cmd.env("LD_LIBRARY_PATH", std::env::join_paths(kept).unwrap());
    }
}

/// The checkout (where launch/ and configs/ are).
fn checkout() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The instructions of a Containerfile: (keyword, rest), continuation
/// lines joined and comments dropped.
fn containerfile(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut line = String::new();
    for raw in text.lines() {
        let l = raw.trim();
        if l.starts_with('#') || (l.is_empty() && line.is_empty()) {
            continue;
        }
        match l.strip_suffix('\\') {
            Some(part) => line += part,
            None => {
                line += l;
                let (k, rest) = line.trim().split_once(' ').unwrap_or((line.trim(), ""));
                out.push((k.to_uppercase(), rest.trim().to_string()));
                line.clear();
            }
        }
    }
    out
}

/// The body of section `%name` of an Apptainer definition.
fn def_section(text: &str, name: &str) -> String {
    let mut inside = false;
    let mut body = String::new();
    for l in text.lines() {
        if let Some(s) = l.strip_prefix('%') {
            inside = s.trim() == name;
            continue;
        }
        if inside {
            body += l.trim();
            body.push('\n');
        }
    }
    body
}

#[test]
fn the_worker_image_recipes_share_one_build_step_that_builds_a_worker_which_serves_a_run() {
    let _g = serial();
    let root = checkout();
    let file = read(&root.join("launch/image/Containerfile"));
    let steps = containerfile(&file);
    let froms = steps.iter().filter(|(k, _)| k == "FROM").count();
    assert_eq!(froms, 2, "a build stage and a runtime stage: {steps:?}");
    let build_step = "./launch/image-build --slim";
    assert!(
        steps.contains(&("RUN".into(), build_step.into())),
        "{steps:?}"
    );
    // The runtime stage keeps what the build step leaves, and starts the
    // entry point the test runs below.
    for kept in ["bin", ".venv", "launch"] {
        let copy = format!("--from=build /opt/pedigree/{kept} /opt/pedigree/{kept}");
        assert!(steps.contains(&("COPY".into(), copy.clone())), "{copy}");
    }
    assert!(steps.contains(&(
        "ENTRYPOINT".into(),
        "[\"/opt/pedigree/launch/container-worker\"]".into()
    )));
    let def = read(&root.join("launch/image/pedigree-worker.def"));
    assert!(
        def_section(&def, "post").contains(&format!("cd /opt/pedigree && {build_step}")),
        "{def}"
    );
    assert!(def_section(&def, "runscript")
        .contains("exec /opt/pedigree/launch/container-worker \"$@\""));
    // The build step itself, as the images run it (without --slim, which
    // would delete this checkout's build folder).
    let tmp = tempfile::tempdir().unwrap();
    let bin = tmp.path().join("bin");
    let mut build = std::process::Command::new(root.join("launch/image-build"));
    outside_cargo(&mut build);
    let out = build.env("PEDIGREE_IMAGE_BIN", &bin).output().unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(bin.join("pedigree").exists());
    // The entry point, configured from the environment as a pod is, serves
    // a run to completion.
    let run = Run::new("image", 17640, 3, "max_species = 2\nmax_mutations = 0", "");
    let mut manager = run.manager("manager.log");
    let creds = run.worker_credentials();
    let log = run.dir.path().join("container-worker.log");
    let mut entry = std::process::Command::new(root.join("launch/container-worker"));
    entry
        .env("PEDIGREE_IMAGE_BIN", &bin)
        .env("PEDIGREE_RUN", &run.name)
        .env("PEDIGREE_CONNECT", format!("tls/127.0.0.1:{}", run.port))
        .env("PEDIGREE_CREDENTIALS", &creds)
        .env("PEDIGREE_WORKER_ID", "pod.example-0")
        .env("PEDIGREE_WORKERS_DIR", tmp.path().join("work"));
    let mut worker = spawn_command(entry, &log);
    assert!(
        worker.wait("container-worker").success(),
        "{}",
        read(&worker.log)
    );
    assert!(
        manager.wait("the manager").success(),
        "{}",
        read(&manager.log)
    );
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    assert!(
        jobs(&s).iter().all(|j| j["worker"] == "pod-example-0"),
        "{s:#}"
    );
}

#[test]
fn the_kubernetes_example_is_valid_against_the_schemas_of_its_objects() {
    let root = checkout();
    let manifest = root.join("launch/k8s/workers.yaml");
    let validate = root.join(".venv/bin/kubernetes-validate");
    assert!(
        validate.exists(),
        "{} is missing: ./launch/setup --tests installs kubernetes-validate into .venv",
        validate.display()
    );
    // The oldest Kubernetes it is for (backoffLimitPerIndex) and the newest
    // the validator knows.
    for version in ["1.29.0", "1.37.0"] {
        let out = std::process::Command::new(&validate)
            .args(["--strict", "-k", version])
            .arg(&manifest)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "Kubernetes {version}: {text}");
        assert_eq!(text.matches("passed").count(), 3, "{text}");
    }
    // The validator itself refuses a field the schema lacks.
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.yaml");
    std::fs::write(
        &bad,
        read(&manifest).replace("completionMode:", "completionMod:"),
    )
    .unwrap();
    let out = std::process::Command::new(&validate)
        .arg("--strict")
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success(), "a misspelt field passed");
    // Every variable the pods set is one the entry point reads.
    let entry = read(&root.join("launch/container-worker"));
    for l in read(&manifest).lines() {
        if let Some(name) = l.trim().strip_prefix("- name: PEDIGREE_") {
            assert!(
                entry.contains(&format!("PEDIGREE_{name}")),
                "PEDIGREE_{name}"
            );
        }
    }
}

#[test]
fn workers_submitted_by_hand_from_the_batch_script_template_complete_a_run() {
    let _g = serial();
    let cluster = slurm::Cluster::start();
    let run = Run::new(
        "slurmhand",
        17604,
        3,
        "max_species = 2\nmax_mutations = 0",
        "",
    );
    let mut manager = run.manager("manager.log");
    let creds = run.worker_credentials();
    let out = cluster
        .command("sbatch")
        .arg("--parsable")
        .arg("--array=0-1")
        .arg("--cpus-per-task=1")
        .arg(format!(
            "--output={}/hand-%A_%a.log",
            run.dir.path().display()
        ))
        .arg(checkout().join("launch/slurm-worker.sbatch"))
        .args(["--run", &run.name, "--connect"])
        .arg(format!("tls/127.0.0.1:{}", run.port))
        .arg("--credentials")
        .arg(&creds)
        .env("PEDIGREE_BIN", env!("CARGO_BIN_EXE_pedigree"))
        .env("PEDIGREE_WORKERS_DIR", run.dir.path().join("workers"))
        .current_dir(run.dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "sbatch: {out:?}");
    let job = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert!(
        manager.wait("the manager").success(),
        "{}\n{}",
        read(&manager.log),
        cluster.logs()
    );
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    for j in jobs(&s) {
        let w = j["worker"].as_str().unwrap_or_default();
        assert!(w.starts_with(&format!("slurm-{job}_")), "{j}");
    }
    // Each task kept its folder where PEDIGREE_WORKERS_DIR said.
    assert!(run
        .worker_dir(&format!("slurm-{job}_0"))
        .join("cache")
        .exists());
}
