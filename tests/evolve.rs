//! The evolution as real processes: a manager and workers over zenoh on
//! loopback, each a `pedigree` process, with kills and corrupt blobs.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::evolution::*;
use common::{
    dashboard_metrics, episode_links, pedigree, report_page, sample, scrape, succeed, Sample,
};

#[test]
fn a_tiny_evolution_completes_with_a_manager_and_two_workers() {
    let _g = serial();
    let run = Run::new("tiny", 17501, 400, "max_species = 3\nmax_mutations = 1", "");
    let mut manager = run.manager("manager.log");
    let mut w0 = run.worker("w0", &[]);
    let mut w1 = run.worker("w1", &[]);
    // Two foreign workers all along: one with a certificate from another
    // CA (same names, same file layout), one with no TLS at all.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let foreign = run.dir.path().join("foreign-certs");
    succeed(
        std::process::Command::new(root.join("launch/make-certs"))
            .arg(&foreign)
            .arg("127.0.0.1"),
    );
    let patience = ["--manager-timeout-s", "20"];
    let mut forged = run.worker_at(
        "forged",
        "tls/127.0.0.1:17501",
        &[&patience[..], &["--credentials", foreign.to_str().unwrap()]].concat(),
    );
    let mut plain = run.worker_at("plain", "tcp/127.0.0.1:17501", &patience);
    let status = manager.wait("the manager");
    assert!(status.success(), "{}", read(&manager.log));
    assert!(w0.wait("w0").success(), "{}", read(&w0.log));
    assert!(w1.wait("w1").success(), "{}", read(&w1.log));
    for p in [&mut forged, &mut plain] {
        assert!(!p.wait("an intruder").success());
        assert!(read(&p.log).contains("no manager"), "{}", read(&p.log));
    }
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true);
    let sp = species(&s);
    assert!(sp.len() >= 3, "{s:#}");
    // A child with both specialists as parents, each relabelling its terrain.
    let child = sp.iter().find(|x| x["generation"] == 1).expect("a child");
    let parents = child["parents"].as_array().unwrap();
    assert_eq!(parents.len(), 2);
    assert!(matrix_complete(&s), "{s:#}");
    // Progress kept every lease alive: nothing failed, nothing ran twice.
    assert!(
        jobs(&s)
            .iter()
            .all(|j| j["attempt"] == 1 && j["state"] == "done"),
        "{s:#}"
    );
    // One terrain mutation was admitted under the minimal criterion.
    let admitted: Vec<_> = s["terrains"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["admitted"] == true)
        .collect();
    assert_eq!(admitted.len(), 1, "{s:#}");
    // Both workers did work.
    let by: std::collections::HashSet<_> = jobs(&s)
        .iter()
        .map(|j| j["worker"].as_str().unwrap_or("").to_string())
        .collect();
    assert!(by.contains("w0") && by.contains("w1"), "{by:?}");
    assert_eq!(by.len(), 2, "only the run's workers got jobs: {by:?}");
    // The report.
    let report = run.run_dir().join("report");
    for f in [
        "pedigree.svg",
        "pedigree.dot",
        "scores.csv",
        "scores.png",
        "annecs.csv",
        "summary.md",
    ] {
        let p = report.join(f);
        assert!(p.metadata().map(|m| m.len() > 0).unwrap_or(false), "{p:?}");
    }
    let png = png::Decoder::new(std::fs::File::open(report.join("scores.png")).unwrap())
        .read_info()
        .unwrap();
    assert!(png.info().width > 100 && png.info().height > 100);
    let csv = read(&report.join("scores.csv"));
    assert_eq!(csv.lines().count(), sp.len() + 1, "{csv}");
    // The best species of each active terrain was recorded, and linked.
    let summary = read(&report.join("summary.md"));
    let links = episode_links(&summary);
    let active = s["terrains"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["status"] == "active")
        .count();
    assert_eq!(links.len(), active, "{summary}");
    for l in links {
        assert!(report.join(&l).exists(), "{l}");
        assert!(
            report.join(&l).with_file_name("episode.json").exists(),
            "{l}"
        );
    }
    let dot = succeed(
        pedigree()
            .arg("tree")
            .arg(run.run_dir())
            .args(["--format", "dot"]),
    );
    let dot = String::from_utf8_lossy(&dot.stdout);
    assert!(
        dot.contains(&format!("-> {}", child["name"].as_str().unwrap())),
        "{dot}"
    );
    let svg = succeed(
        pedigree()
            .arg("tree")
            .arg(run.run_dir())
            .args(["--format", "svg"]),
    );
    assert!(String::from_utf8_lossy(&svg.stdout).starts_with("<svg"));
    // Every blob in the store verifies.
    for x in sp {
        let blob = run
            .run_dir()
            .join("blobs")
            .join(x["blob"].as_str().unwrap());
        let bytes = std::fs::read(&blob).unwrap();
        use sha2::Digest;
        let got: String = sha2::Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(got, x["blob"].as_str().unwrap());
    }
}

#[test]
fn a_killed_worker_s_job_is_requeued_and_finished_by_the_other() {
    let _g = serial();
    let run = Run::new(
        "killw",
        17502,
        400,
        "max_species = 3\nmax_mutations = 0",
        "",
    );
    let mut manager = run.manager("manager.log");
    let mut w0 = run.worker("w0", &[]);
    // w0 gets going on a job before w1 exists.
    let victim = run.wait_for_lease("w0");
    // Mid-training: its learner has written some iterations.
    let metrics_glob = run.worker_dir("w0").join("jobs");
    let start = Instant::now();
    while !has_metrics_rows(&metrics_glob) {
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "w0 never trained"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    w0.kill9();
    let mut w1 = run.worker("w1", &[]);
    assert!(
        manager.wait("the manager").success(),
        "{}",
        read(&manager.log)
    );
    assert!(w1.wait("w1").success(), "{}", read(&w1.log));
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    assert_eq!(species(&s).len(), 3, "two specialists and one child: {s:#}");
    let j = jobs(&s).iter().find(|j| j["id"] == victim).unwrap();
    assert_eq!(j["state"], "done", "{j:#}");
    assert_eq!(j["worker"], "w1");
    assert_eq!(j["attempt"], 2, "{j:#}");
    assert!(j["failures"][0].as_str().unwrap().contains("w0"), "{j:#}");
    assert!(jobs(&s).iter().all(|j| j["state"] == "done"), "{s:#}");
    // w0's job graph died with it (its launcher got SIGTERM through
    // PDEATHSIG): no iceoryx2 services of the run are left.
    let job = format!("killw-j{victim}a1");
    let ls = succeed(pedigree().args(["ipc", "ls", "--job", &job]));
    let ls = String::from_utf8_lossy(&ls.stdout);
    assert!(!ls.contains(&job), "{ls}");
}

fn has_metrics_rows(dir: &Path) -> bool {
    fn walk(d: &Path) -> bool {
        let Ok(rd) = std::fs::read_dir(d) else {
            return false;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                if walk(&p) {
                    return true;
                }
            } else if p.file_name().is_some_and(|n| n == "metrics.csv")
                && read(&p).lines().count() >= 3
            {
                return true;
            }
        }
        false
    }
    walk(dir)
}

#[test]
fn a_killed_manager_resumes_from_the_store_with_nothing_lost_or_run_twice() {
    let _g = serial();
    let run = Run::new("killm", 17503, 20, "max_species = 3\nmax_mutations = 1", "");
    let mut manager = run.manager("manager.log");
    let mut w0 = run.worker("w0", &[]);
    let mut w1 = run.worker("w1", &[]);
    let before = run.wait_for("a first species", |s| !species(s).is_empty());
    // A second manager of a live run is refused before it opens the store.
    assert_refused_as_second(
        run.manager("manager-dup.log"),
        "manager",
        manager.child.id(),
    );
    manager.kill9();
    let first: Vec<String> = species(&before)
        .iter()
        .map(|s| s["blob"].as_str().unwrap().to_string())
        .collect();
    std::thread::sleep(Duration::from_millis(500));
    let mut manager = run.manager("manager2.log");
    assert!(
        manager.wait("the manager").success(),
        "{}",
        read(&manager.log)
    );
    assert!(w0.wait("w0").success(), "{}", read(&w0.log));
    assert!(w1.wait("w1").success(), "{}", read(&w1.log));
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    let sp = species(&s);
    assert_eq!(sp.len(), 3, "{s:#}");
    for b in &first {
        assert!(
            sp.iter().any(|x| x["blob"] == b.as_str()),
            "species {b} lost"
        );
    }
    assert!(matrix_complete(&s), "{s:#}");
    // Each job counted once: one species per train job, every job done.
    let trains = jobs(&s).iter().filter(|j| j["kind"] != "evaluate").count();
    assert_eq!(trains, 3, "{s:#}");
    assert!(jobs(&s).iter().all(|j| j["state"] == "done"), "{s:#}");
    assert!(
        read(&manager.log).contains("manager:"),
        "{}",
        read(&manager.log)
    );
}

#[test]
fn a_worker_whose_manager_is_gone_past_zenoh_s_lease_reopens_its_session_and_keeps_its_lease() {
    let _g = serial();
    let run = Run::new(
        "reopen",
        17515,
        300,
        "max_species = 2\nmax_mutations = 0",
        "",
    );
    let mut manager = run.manager("manager.log");
    let mut w0 = run.worker("w0", &[]);
    let victim = run.wait_for_lease("w0");
    manager.kill9();
    // Longer than the silence after which a worker opens a new zenoh
    // session (15 s) and the probe that finds it (3 s).
    std::thread::sleep(Duration::from_secs(21));
    let mut manager = run.manager("manager2.log");
    assert!(
        manager.wait("the manager").success(),
        "{}",
        read(&manager.log)
    );
    assert!(w0.wait("w0").success(), "{}", read(&w0.log));
    let said = read(&w0.log);
    assert!(said.contains("opening zenoh session 1"), "{said}");
    assert!(
        said.contains("the manager answered on zenoh session"),
        "{said}"
    );
    for l in said
        .lines()
        .filter(|l| l.contains("zenoh session") || l.contains("attempt"))
    {
        eprintln!("  {l}");
    }
    // The new session's token carries the same session id, so the
    // restarted manager finds the lease's holder alive: the job is done at
    // its first attempt, by the worker that held it.
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    let j = jobs(&s).iter().find(|j| j["id"] == victim).unwrap();
    assert_eq!(
        (
            j["state"].as_str(),
            j["attempt"].as_i64(),
            j["worker"].as_str()
        ),
        (Some("done"), Some(1), Some("w0")),
        "{j:#}\n{said}\n{}",
        read(&manager.log)
    );
}

#[test]
fn a_corrupt_blob_is_refused_and_replaced_or_fails_the_job_with_that_reason() {
    let _g = serial();
    // 1. A corrupt copy in the worker's cache: refused, a good copy fetched.
    let run = Run::new("cache", 17504, 3, "max_species = 3\nmax_mutations = 0", "");
    let mut manager = run.manager("manager.log");
    let mut w = run.worker("w0", &["--max-jobs", "2"]);
    assert!(w.wait("w0").success(), "{}", read(&w.log));
    let s = run.status().unwrap();
    assert_eq!(species(&s).len(), 2, "{s:#}\n{}", read(&w.log));
    let sha = species(&s)[0]["blob"].as_str().unwrap().to_string();
    let cached = run.worker_dir("w0").join("cache").join(&sha);
    flip_a_byte(&cached);
    let mut w = run.worker("w0", &[]);
    assert!(
        manager.wait("the manager").success(),
        "{}",
        read(&manager.log)
    );
    assert!(w.wait("w0").success(), "{}", read(&w.log));
    let log = read(&w.log);
    assert!(
        log.contains("refusing cached blob") && log.contains(&sha),
        "{log}"
    );
    let s = run.status().unwrap();
    assert_eq!(species(&s).len(), 3, "the child was trained: {s:#}");

    // 2. A corrupt copy in the manager's store: the job fails with that reason.
    let run = Run::new("store", 17505, 3, "max_species = 3\nmax_mutations = 0", "");
    let mut manager = run.manager("manager.log");
    let mut w = run.worker("w0", &["--max-jobs", "2"]);
    assert!(w.wait("w0").success(), "{}", read(&w.log));
    let s = run.status().unwrap();
    let sha = species(&s)[0]["blob"].as_str().unwrap().to_string();
    flip_a_byte(&run.run_dir().join("blobs").join(&sha));
    // A fresh worker has no cached copy.
    let mut w = run.worker("w1", &[]);
    assert!(
        manager.wait("the manager").success(),
        "{}",
        read(&manager.log)
    );
    assert!(w.wait("w1").success(), "{}", read(&w.log));
    let s = run.status().unwrap();
    let child = jobs(&s).iter().find(|j| j["kind"] == "child").unwrap();
    assert_eq!(child["state"], "failed", "{s:#}");
    let reasons = child["failures"].to_string();
    assert!(
        reasons.contains("corrupt") && reasons.contains(&sha),
        "{reasons}"
    );
    assert_eq!(species(&s).len(), 2);
    // The bad bytes are kept aside, not served again.
    assert!(run
        .run_dir()
        .join("blobs")
        .join(format!("{sha}.corrupt"))
        .exists());
    let summary = read(&run.run_dir().join("report").join("summary.md"));
    assert!(summary.contains("Failed jobs"), "{summary}");
}

fn flip_a_byte(p: &Path) {
    let mut bytes = std::fs::read(p).unwrap();
    let i = bytes.len() / 2;
    bytes[i] ^= 0x40;
    std::fs::write(p, bytes).unwrap();
}

#[test]
fn bad_configs_are_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(
        &p,
        "name = \"bad\"\n[[pool.terrains]]\nkind = \"flat\"\ndifficulty = 0.0\n[specialist]\nschedule = { kind = \"constant\", weight = 0.5 }\nbudget = { iterations = 3 }\n[child]\nschedule = { kind = \"exp\", lambda = 0.9 }\nbudget = { iterations = 3 }\n",
    )
    .unwrap();
    let err = common::fail(
        pedigree()
            .arg("manager")
            .arg(&p)
            .arg("--out")
            .arg(dir.path()),
    );
    assert!(
        err.contains("bad.toml") && err.contains("specialist.schedule"),
        "{err}"
    );
    let err = common::fail(pedigree().arg("status").arg(dir.path().join("nope")));
    assert!(err.contains("nope"), "{err}");
}

#[test]
fn evolve_stopped_with_sigterm_gives_jobs_back_and_resumes_to_completion() {
    let _g = serial();
    let run = Run::new(
        "stopgo",
        17506,
        400,
        "max_species = 3\nmax_mutations = 0",
        "workers = 2",
    );
    // The manager, the workers and their jobs' processes serve Prometheus
    // metrics, each on a port of its own.
    let targets = run.dir.path().join("targets");
    let mut first = run.evolve_with(
        "evolve1.log",
        &[
            "--metrics-addr",
            "127.0.0.1:0",
            "--metrics-targets",
            targets.to_str().unwrap(),
        ],
        &[],
    );
    run.wait_for("a job in training", |s| {
        jobs(s).iter().any(|j| {
            j["state"] == "leased" && j["worker"].as_str().is_some_and(|w| w.starts_with('w'))
        })
    });
    std::thread::sleep(Duration::from_millis(1500));
    a_run_s_processes_serve_metrics_that_move(&targets);
    // A second evolve of the live run is refused, naming the first.
    assert_refused_as_second(run.evolve("evolve-dup.log"), "evolve", first.child.id());
    succeed(
        std::process::Command::new("kill")
            .arg("-TERM")
            .arg(first.child.id().to_string()),
    );
    first.wait("evolve after SIGTERM");
    let left: Vec<_> = std::fs::read_dir(&targets)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name())
        .collect();
    assert!(left.is_empty(), "metrics targets left behind: {left:?}");
    let s = run.status().unwrap();
    assert_eq!(s["complete"], false, "{s:#}");
    // Given back, not failed: no job is leased or carries a failure.
    for j in jobs(&s) {
        assert_ne!(j["state"], "leased", "{s:#}");
        assert!(j["failures"].as_array().unwrap().is_empty(), "{s:#}");
    }
    let mut second = run.evolve("evolve2.log");
    assert!(second.wait("evolve").success(), "{}", read(&second.log));
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    assert_eq!(species(&s).len(), 3, "{s:#}");
    assert!(run.run_dir().join("report").join("summary.md").exists());
}

/// The manager and both workers serve their gauges under the run's name;
/// a worker's job iteration moves while it trains; every manager and
/// worker metric the Grafana dashboard asks for is served.
fn a_run_s_processes_serve_metrics_that_move(targets: &Path) {
    let of = |scraped: &[(String, Vec<Sample>)], role: &str| -> Vec<Vec<Sample>> {
        scraped
            .iter()
            .map(|(_, s)| s.clone())
            .filter(|s| {
                sample(s, "process_cpu_seconds_total", &[("pedigree_role", role)]).is_some()
            })
            .collect()
    };
    let start = Instant::now();
    let first = loop {
        let s = scrape(targets);
        let training = of(&s, "worker")
            .iter()
            .any(|w| sample(w, "pedigree_worker_job_iteration", &[]).is_some_and(|i| i >= 1.0));
        if of(&s, "manager").len() == 1 && of(&s, "worker").len() == 2 && training {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "no training worker's metrics: {s:?}"
        );
        std::thread::sleep(Duration::from_millis(300));
    };
    let manager = &of(&first, "manager")[0];
    let run = [("pedigree_run", "stopgo")];
    assert_eq!(
        sample(manager, "pedigree_manager_workers_alive", &run),
        Some(2.0)
    );
    assert!(sample(manager, "pedigree_manager_leases", &run).unwrap() >= 1.0);
    assert!(sample(manager, "pedigree_manager_jobs", &[("state", "leased")]).unwrap() >= 1.0);
    let iteration = |s: &[(String, Vec<Sample>)]| -> f64 {
        of(s, "worker")
            .iter()
            .filter_map(|w| sample(w, "pedigree_worker_job_iteration", &run))
            .sum()
    };
    let before = iteration(&first);
    let second = loop {
        std::thread::sleep(Duration::from_millis(500));
        let s = scrape(targets);
        if iteration(&s) > before {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "the workers' iterations did not move"
        );
    };
    let served: std::collections::BTreeSet<String> = second
        .iter()
        .flat_map(|(_, s)| s.iter().map(|x| x.name.clone()))
        .collect();
    for name in dashboard_metrics() {
        if name.starts_with("pedigree_manager_") || name.starts_with("pedigree_worker_") {
            assert!(
                served.contains(&name),
                "the dashboard asks for {name}, which no process serves"
            );
        }
    }
}

#[test]
fn a_tiny_four_generation_evolution_reaches_generation_three_and_reports_each() {
    let _g = serial();
    let run = Run::from_tiny(&Tiny {
        name: "lifelong",
        seed: 1,
        port: 17513,
        iterations: 6,
        limits: "max_species = 8\nmax_mutations = 1",
        extra: "workers = 2",
        max_generations: 3,
        lease_s: 10.0,
        max_attempts: 2,
        checkpoint_every: 1000,
    });
    let dry = succeed(
        pedigree()
            .arg("evolve")
            .arg(&run.config)
            .arg("--out")
            .arg(run.out())
            .arg("--dry-run"),
    );
    let dry = String::from_utf8_lossy(&dry.stdout);
    assert!(
        dry.contains("evolution lifelong") && dry.contains("estimated: "),
        "{dry}"
    );
    assert!(!run.run_dir().exists(), "a dry run made the run folder");
    let mut evolve = run.evolve("evolve.log");
    assert!(evolve.wait("evolve").success(), "{}", read(&evolve.log));
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    let sp = species(&s);
    let deepest = sp
        .iter()
        .map(|x| x["generation"].as_u64().unwrap())
        .max()
        .unwrap();
    assert_eq!(deepest, 3, "grandchildren of grandparents: {s:#}");
    let report = run.run_dir().join("report");
    // One row per generation, 0 to 3, each with its best union.
    let generations = read(&report.join("generations.csv"));
    let rows: Vec<&str> = generations.lines().skip(1).collect();
    assert_eq!(rows.len(), 4, "{generations}");
    for (g, row) in rows.iter().enumerate() {
        assert!(row.starts_with(&format!("{g},")), "{generations}");
        let best_union: f64 = row.split(',').nth(3).unwrap().parse().unwrap();
        assert!(best_union.is_finite(), "{generations}");
    }
    // A margin for every child, its interval around it.
    let margins = read(&report.join("margins.csv"));
    let children = sp.iter().filter(|x| x["generation"] != 0).count();
    assert_eq!(margins.lines().count(), children + 1, "{margins}");
    for row in margins.lines().skip(1) {
        let v: Vec<f64> = row.split(',').skip(2).map(|x| x.parse().unwrap()).collect();
        assert!(
            v[7] <= v[6] && v[6] <= v[8],
            "margin outside its interval: {row}"
        );
        assert!(
            (v[6] - (v[0] - v[3])).abs() < 2e-3,
            "margin is child − parent: {row}"
        );
    }
    let png = png::Decoder::new(std::fs::File::open(report.join("generations.png")).unwrap())
        .read_info()
        .unwrap();
    assert!(png.info().width > 100 && png.info().height > 100);
    let svg = read(&report.join("pedigree-margin.svg"));
    assert!(svg.contains("coloured by margin"), "{svg}");
    let summary = read(&report.join("summary.md"));
    for section in [
        "## Species",
        "## Generations",
        "## Policy mean against sampled actions",
    ] {
        assert!(summary.contains(section), "{section} missing:\n{summary}");
    }
    assert!(
        summary.contains("Generation 3's best against generation 0's: "),
        "{summary}"
    );
    // Every species' iterations and what ended them: here its iterations.
    assert!(summary.contains("| 6 (6) |"), "{summary}");
    assert!(!summary.contains("minutes cap**"), "{summary}");
    // The page that ties the report together renders whole.
    let page = report_page(&report.join("index.html"));
    assert_eq!(page["title"], "Evolution run lifelong", "{page}");
    assert_eq!(
        page["nodes"].as_u64().unwrap() as usize,
        2 * sp.len(),
        "{page}"
    );
    assert!(page["images"].as_u64().unwrap() >= 1, "{page}");
    assert_eq!(page["cells"], page["cell_titles"], "{page}");
}

#[test]
fn over_mutual_tls_only_certified_workers_get_jobs() {
    let _g = serial();
    let tmp = tempfile::tempdir().unwrap();
    let certs = tmp.path().join("certs");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    succeed(
        std::process::Command::new(root.join("launch/make-certs"))
            .arg(&certs)
            .arg("127.0.0.1"),
    );
    // An intruder: signed by the same CA, but not CN=pedigree-worker.
    let ssl = |args: &[&str]| {
        succeed(
            std::process::Command::new("openssl")
                .args(args)
                .current_dir(&certs),
        );
    };
    ssl(&[
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-subj",
        "/CN=intruder",
        "-keyout",
        "intruder.key",
        "-out",
        "intruder.csr",
    ]);
    ssl(&[
        "x509",
        "-req",
        "-in",
        "intruder.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-days",
        "2",
        "-out",
        "intruder.pem",
    ]);
    let with_certs = |file: &str, out: &str, key: &str| -> PathBuf {
        let text = read(&root.join("configs/zenoh").join(file))
            .replace("certs/", &format!("{}/", certs.display()))
            .replace("worker.key", &format!("{key}.key"))
            .replace("worker.pem", &format!("{key}.pem"));
        let p = tmp.path().join(out);
        std::fs::write(&p, text).unwrap();
        p
    };
    let manager_z = with_certs("manager-tls.json5", "manager.json5", "worker");
    let worker_z = with_certs("worker-tls.json5", "worker.json5", "worker");
    let intruder_z = with_certs("worker-tls.json5", "intruder.json5", "intruder");
    let run = Run::new("tls", 17507, 300, "max_species = 2\nmax_mutations = 0", "");
    let text = read(&run.config).replace(
        "listen = \"tls/127.0.0.1:17507\"",
        &format!(
            "listen = \"tls/127.0.0.1:17507\"\nzenoh_config = \"{}\"",
            manager_z.display()
        ),
    );
    std::fs::write(&run.config, text).unwrap();
    let mut manager = run.manager("manager.log");
    let endpoint = "tls/127.0.0.1:17507";
    let worker = |id: &str, z: &Path, extra: &[&str]| {
        let own = ["--zenoh-config", z.to_str().unwrap()];
        run.worker_at(id, endpoint, &[&own[..], extra].concat())
    };
    let mut w = worker("w0", &worker_z, &[]);
    run.wait_for_lease("w0");
    // The access control hides the running manager from the intruder.
    let mut intruder = worker("intruder", &intruder_z, &["--manager-timeout-s", "4"]);
    assert!(!intruder.wait("intruder").success());
    assert!(
        read(&intruder.log).contains("no manager"),
        "{}",
        read(&intruder.log)
    );
    assert!(
        manager.child.try_wait().unwrap().is_none(),
        "the manager was up all along"
    );
    assert!(
        manager.wait("the manager").success(),
        "{}",
        read(&manager.log)
    );
    assert!(w.wait("w0").success(), "{}", read(&w.log));
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    assert_eq!(species(&s).len(), 2);
    assert!(jobs(&s).iter().all(|j| j["worker"] == "w0"), "{s:#}");
}

#[test]
fn a_worker_frozen_past_its_lease_has_its_late_result_refused() {
    let _g = serial();
    let run = Run::new(
        "frozen",
        17508,
        300,
        "max_species = 2\nmax_mutations = 0",
        "",
    );
    let mut manager = run.manager("manager.log");
    let mut w0 = run.worker("w0", &["--max-jobs", "1"]);
    let victim = run.wait_for_lease("w0");
    let signal = |sig: &str| {
        succeed(
            std::process::Command::new("kill")
                .arg(sig)
                .arg(w0.child.id().to_string()),
        );
    };
    signal("-STOP");
    // No progress for longer than lease_s (5 s): the lease is released and
    // another worker takes the job as attempt 2.
    let mut w1 = run.worker("w1", &[]);
    run.wait_for("attempt 2 to be granted", |s| {
        jobs(s)
            .iter()
            .any(|j| j["id"] == victim && j["attempt"] == 2)
    });
    signal("-CONT");
    assert!(w0.wait("w0").success(), "{}", read(&w0.log));
    assert!(
        manager.wait("the manager").success(),
        "{}",
        read(&manager.log)
    );
    assert!(w1.wait("w1").success(), "{}", read(&w1.log));
    run.assert_late_result_refused(&w0, victim, "w1", 2);
}

/// A size-limited tmpfs mounted for one test, unmounted when dropped.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(at: &Path, size: &str) -> SmallDisk {
        std::fs::create_dir_all(at).unwrap();
        let out = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "this test mounts a tmpfs (as root): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        SmallDisk(at.to_path_buf())
    }

    /// Writes a filler file until the disk is full; returns its path.
    fn fill(&self) -> PathBuf {
        use std::io::Write;
        let path = self.0.join("filler");
        let mut f = std::fs::File::create(&path).unwrap();
        let chunk = vec![0u8; 64 << 10];
        while f.write_all(&chunk).is_ok() {}
        let _ = f.sync_all();
        path
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.0)
            .status();
    }
}

#[test]
fn a_full_disk_stops_the_run_with_its_path_damages_nothing_and_the_run_resumes() {
    let _g = serial();
    let run = Run::new(
        "fulldisk",
        17509,
        400,
        "max_species = 3\nmax_mutations = 0",
        "workers = 2",
    );
    // The whole run folder (store, blobs, job folders, logs) on 64 MB.
    let disk = SmallDisk::mount(&run.out(), "64m");
    let mut first = run.evolve("evolve1.log");
    run.wait_for("a species and a job in training", |s| {
        !species(s).is_empty() && jobs(s).iter().any(|j| j["state"] == "leased")
    });
    let filler = disk.fill();
    let status = first.wait("evolve on a full disk");
    let said = read(&first.log);
    assert!(!status.success(), "{said}");
    assert!(
        said.contains("is full") && said.contains(&run.run_dir().display().to_string()),
        "evolve names the full folder: {said}"
    );
    // Nothing already stored is damaged: store, pedigree, blobs, checkpoints.
    let check = pedigree()
        .arg("verify")
        .arg(run.run_dir())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let before = run.status().unwrap();
    // No job failed for good, or counted a failure, because of the disk.
    for j in jobs(&before) {
        assert_ne!(j["state"], "failed", "{before:#}");
    }
    // Room again: the same command resumes and completes.
    std::fs::remove_file(&filler).unwrap();
    let mut second = run.evolve("evolve2.log");
    assert!(second.wait("evolve").success(), "{}", read(&second.log));
    let s = run.status().unwrap();
    assert_eq!(s["complete"], true, "{s:#}");
    assert_eq!(species(&s).len(), 3, "{s:#}");
    for old in species(&before) {
        assert!(
            species(&s).iter().any(|x| x["blob"] == old["blob"]),
            "species {} kept",
            old["name"]
        );
    }
    let check = pedigree()
        .arg("verify")
        .arg(run.run_dir())
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stdout)
    );
}

#[test]
fn the_control_plane_benchmark_counts_every_job_once_with_and_without_a_manager_kill() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("control.csv");
    let out = succeed(
        pedigree()
            .args([
                "bench",
                "control-plane",
                "--workers",
                "3",
                "--jobs-per-worker",
            ])
            .args([
                "4",
                "--job-s",
                "0.2",
                "--progress-s",
                "0.1",
                "--port",
                "17514",
            ])
            .arg("--out")
            .arg(dir.path().join("runs"))
            .arg("--csv")
            .arg(&csv),
    );
    let table = String::from_utf8_lossy(&out.stdout);
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |row: &[&str], name: &str| -> String {
        row[header.iter().position(|h| *h == name).unwrap()].to_string()
    };
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2, "{table}");
    for (row, killed) in rows.iter().zip(["no", "yes"]) {
        assert_eq!(col(row, "killed"), killed, "{table}");
        assert_eq!(col(row, "jobs"), "12", "{table}");
        assert_eq!(col(row, "lost_or_doubled"), "0", "{table}");
        assert_eq!(col(row, "verify"), "whole", "{table}");
        let p99: f64 = col(row, "claim_p99_ms").parse().unwrap();
        assert!(p99 > 0.0, "{table}");
    }
    // The killed run's manager really was killed and restarted.
    let log = std::fs::read_to_string(dir.path().join("runs/load-3-kill.manager.log")).unwrap();
    assert_eq!(log.matches("listening on").count(), 2, "{log}");
}
