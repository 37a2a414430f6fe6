//! `pedigree bench control-plane`: the manager, as its own process with
//! its store and mutual TLS, under N simulated workers
//! ([`pedigree_runtime::loadtest`]) on loopback, one run per N, and each N
//! again with the manager SIGKILLed halfway and restarted. A row per run:
//! claims/s, claim, upload and report latency p50/p99, the manager's CPU
//! and peak RSS, the store's size, and whether every job was done exactly
//! once and `pedigree verify` finds the run whole.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use pedigree_learn::checkpoint::{self, Provenance, SaveRequest};
use pedigree_learn::{ActorCritic, EnvSpec, Ppo};
use pedigree_monitor::process::ProcUnits;
use pedigree_proto::{BlendSchedule, EnvConfig, PolicyConfig, PpoConfig};
use pedigree_runtime::loadtest::{self, quantile, LoadOptions, Midway, Tally, Verdict};
use pedigree_runtime::{credentials, manager};
use rand::SeedableRng;

/// Arguments of `pedigree bench control-plane`.
#[derive(clap::Args)]
pub struct ControlPlaneArgs {
    /// Worker counts, one run each.
    #[arg(long, value_delimiter = ',', default_value = "32,64,128,256")]
    workers: Vec<usize>,
    /// Jobs per worker in a run.
    #[arg(long, default_value_t = 4)]
    jobs_per_worker: usize,
    /// How long a simulated job runs, s (0: it finishes at once).
    #[arg(long, default_value_t = 0.5)]
    job_s: f64,
    /// Progress is sent this often while a job runs, s.
    #[arg(long, default_value_t = 0.25)]
    progress_s: f64,
    /// Skip the runs with the manager killed and restarted halfway.
    #[arg(long)]
    no_kill: bool,
    /// A run that has not ended after this long fails, s.
    #[arg(long, default_value_t = 900.0)]
    timeout_s: f64,
    /// Where the runs go (each run's folder is replaced when it starts).
    #[arg(long, default_value = "runs/bench-control-plane")]
    out: PathBuf,
    /// The manager's loopback port (one run at a time uses it).
    #[arg(long, default_value_t = 17990)]
    port: u16,
    /// Also write the table as CSV here.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Let zenoh listen on the port itself (`control.front_door = false`),
    /// to measure what the manager's front door costs.
    #[arg(long)]
    without_front_door: bool,
}

/// Arguments of the hidden `pedigree bench control-plane-manager`: the
/// manager of one load-test run, as its own process.
#[derive(clap::Args)]
pub struct LoadManagerArgs {
    /// Where run folders go.
    #[arg(long)]
    out: PathBuf,
    /// The run's name.
    #[arg(long)]
    name: String,
    /// The zenoh endpoint to listen on.
    #[arg(long)]
    listen: String,
    /// Jobs in the run.
    #[arg(long)]
    jobs: usize,
    /// Jobs kept queued or leased.
    #[arg(long)]
    open: usize,
    /// `control.front_door = false`.
    #[arg(long)]
    without_front_door: bool,
}

/// `pedigree bench control-plane-manager`.
pub fn serve_manager(args: &LoadManagerArgs) -> Result<()> {
    let run = loadtest::definition(
        &args.name,
        &args.listen,
        args.jobs,
        args.open,
        !args.without_front_door,
    )?;
    let stop = pedigree_learn::session::stop_flag()?;
    let opts = manager::ManagerOptions {
        out: args.out.clone(),
        listen: None,
    };
    manager::run(run, &opts, stop)?;
    Ok(())
}

/// One run's figures.
struct Row {
    workers: usize,
    killed: bool,
    wall_s: f64,
    tally: Tally,
    manager_cpu_s: f64,
    manager_peak_rss: f64,
    verdict: Verdict,
    verified: bool,
}

/// `pedigree bench control-plane`.
pub fn control_plane(args: &ControlPlaneArgs) -> Result<()> {
    if args.workers.is_empty() || args.workers.contains(&0) {
        bail!("--workers: give one or more counts above 0, e.g. 32,64,128,256");
    }
    if !(args.job_s >= 0.0 && args.progress_s > 0.0) {
        bail!("--job-s must be 0 or more and --progress-s above 0");
    }
    std::fs::create_dir_all(&args.out).with_context(|| args.out.display().to_string())?;
    let out = std::fs::canonicalize(&args.out)?;
    let product = product(&out.join("product"))?;
    let product_bytes = pedigree_runtime::blob::pack_manifest(&product.0, product.1.clone())?.len();
    eprintln!(
        "control plane: one manager on loopback, {} jobs per worker, each {:.2} s with progress every {:.2} s, a {:.0} KB checkpoint and a training log uploaded per job",
        args.jobs_per_worker,
        args.job_s,
        args.progress_s,
        product_bytes as f64 / 1e3
    );
    let mut rows = Vec::new();
    for &n in &args.workers {
        for killed in [false, true] {
            if killed && args.no_kill {
                continue;
            }
            let row = one_run(args, &out, n, killed, &product)?;
            print_row(&row, rows.is_empty());
            rows.push(row);
        }
    }
    if let Some(path) = &args.csv {
        write_csv(path, &rows)?;
    }
    let broken: Vec<String> = rows
        .iter()
        .filter(|r| !r.verified || !r.verdict.whole(r.workers * args.jobs_per_worker))
        .map(|r| {
            format!(
                "{} workers{}: {} lost, {} doubled{}{}",
                r.workers,
                if r.killed { " (manager killed)" } else { "" },
                r.verdict.lost.len(),
                r.verdict.doubled.len(),
                if r.verified {
                    ""
                } else {
                    ", pedigree verify failed"
                },
                r.verdict
                    .lost
                    .iter()
                    .chain(&r.verdict.doubled)
                    .chain(&r.tally.errors)
                    .take(3)
                    .map(|s| format!("; {s}"))
                    .collect::<String>()
            )
        })
        .collect();
    if !broken.is_empty() {
        bail!(
            "the control plane lost or doubled work:\n{}",
            broken.join("\n")
        );
    }
    Ok(())
}

/// A real (untrained) policy of the default env, small as policies go
/// (64 × 64 actor and critic): what every simulated job "trains".
fn product(dir: &Path) -> Result<(pedigree_learn::Manifest, Vec<u8>)> {
    let layout = pedigree_sim::VecEnv::layout_of(&EnvConfig::default())?;
    let spec = EnvSpec::of_layout(&layout);
    let cfg = PolicyConfig {
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        ..PolicyConfig::default()
    };
    let policy = ActorCritic::new(&cfg, spec.obs_dim, spec.action_dim, tch::Device::Cpu);
    let ppo = Ppo::new(policy, PpoConfig::default());
    let path = checkpoint::save(
        &ppo,
        SaveRequest {
            dir,
            stem: "ckpt_000003",
            spec: &spec,
            provenance: Provenance {
                run: "load".into(),
                parents: Vec::new(),
                schedule: BlendSchedule::Constant { weight: 0.0 },
                iteration: 3,
                env_steps: 3 * 64 * 24,
                seed: 0,
                code_revision: env!("PEDIGREE_GIT_REV").into(),
                created_unix: 0,
            },
            rng: &rand_chacha::ChaCha8Rng::seed_from_u64(0),
            env_state: serde_json::Value::Null,
            elapsed_s: 0.0,
        },
    )?;
    let m = checkpoint::read_manifest(&path)?;
    let weights_path = dir.join(&m.weights.file);
    let weights =
        std::fs::read(&weights_path).with_context(|| weights_path.display().to_string())?;
    Ok((m, weights))
}

/// The manager process of a run, and the CPU its killed predecessors used.
struct ManagerProc {
    child: Child,
    cpu_before_s: f64,
    peak_rss: f64,
}

fn spawn_manager(args: &[String], log: &Path) -> Result<Child> {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| log.display().to_string())?;
    Ok(Command::new(std::env::current_exe()?)
        .args(args)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()?)
}

/// Waits until the manager says it listens; one that exits first (a
/// port in use, a bad folder) fails the run with its log, rather than
/// leaving the workers to wait for it until the deadline.
fn wait_listening(child: &mut Child, log: &Path) -> Result<()> {
    let until = Instant::now() + Duration::from_secs(120);
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if text.contains("listening on") {
            return Ok(());
        }
        if let Some(status) = child.try_wait()? {
            bail!(
                "the manager exited ({status}) before it listened; {}:\n{text}",
                log.display()
            );
        }
        if Instant::now() > until {
            bail!(
                "the manager did not listen within 120 s; {}:\n{text}",
                log.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn one_run(
    args: &ControlPlaneArgs,
    out: &Path,
    workers: usize,
    killed: bool,
    product: &(pedigree_learn::Manifest, Vec<u8>),
) -> Result<Row> {
    let name = format!("load-{workers}{}", if killed { "-kill" } else { "" });
    let run_dir = out.join(&name);
    if run_dir.exists() {
        std::fs::remove_dir_all(&run_dir).with_context(|| run_dir.display().to_string())?;
    }
    let log = out.join(format!("{name}.manager.log"));
    let _ = std::fs::remove_file(&log);
    credentials::ensure(&run_dir, &name)?;
    let jobs = workers * args.jobs_per_worker;
    let listen = format!("tls/127.0.0.1:{}", args.port);
    let mut manager_args: Vec<String> = [
        "bench",
        "control-plane-manager",
        "--out",
        &out.display().to_string(),
        "--name",
        &name,
        "--listen",
        &listen,
        "--jobs",
        &jobs.to_string(),
        "--open",
        &(2 * workers).to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    if args.without_front_door {
        manager_args.push("--without-front-door".into());
    }
    eprintln!(
        "control plane: {workers} workers, {jobs} jobs{} (manager log {})",
        if killed {
            ", the manager SIGKILLed and restarted halfway"
        } else {
            ""
        },
        log.display()
    );
    let units = ProcUnits::new();
    let mut child = spawn_manager(&manager_args, &log)?;
    wait_listening(&mut child, &log)?;
    let proc = Arc::new(Mutex::new(ManagerProc {
        child,
        cpu_before_s: 0.0,
        peak_rss: 0.0,
    }));
    // The manager's CPU and peak RSS, read while it lives (a process
    // gone from /proc says nothing).
    let cpu_now = Arc::new(Mutex::new(0.0f64));
    let watching = Arc::new(AtomicBool::new(true));
    let watcher = {
        let (proc, cpu_now, watching) = (proc.clone(), cpu_now.clone(), watching.clone());
        std::thread::spawn(move || {
            while watching.load(Ordering::Relaxed) {
                {
                    let mut p = proc.lock().unwrap();
                    let pid = p.child.id();
                    if let Some(cpu) = units.cpu_seconds_of(pid) {
                        *cpu_now.lock().unwrap() = p.cpu_before_s + cpu;
                    }
                    if let Some(rss) = ProcUnits::peak_resident_bytes_of(pid) {
                        p.peak_rss = p.peak_rss.max(rss);
                    }
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    };
    let midway: Option<Midway> = killed.then(|| {
        let (proc, cpu_now, manager_args, log) = (
            proc.clone(),
            cpu_now.clone(),
            manager_args.clone(),
            log.clone(),
        );
        Box::new(move || {
            let mut p = proc.lock().unwrap();
            let _ = p.child.kill();
            let _ = p.child.wait();
            p.cpu_before_s = *cpu_now.lock().unwrap();
            // Long enough for the workers to see it gone.
            std::thread::sleep(Duration::from_secs(1));
            match spawn_manager(&manager_args, &log) {
                Ok(c) => p.child = c,
                Err(e) => eprintln!("control plane: restarting the manager: {e:#}"),
            }
        }) as Midway
    });
    let started = Instant::now();
    let tally = loadtest::drive(
        &LoadOptions {
            run: name.clone(),
            run_dir: run_dir.clone(),
            connect: listen,
            workers,
            job_s: args.job_s,
            progress_s: args.progress_s,
            product: product.clone(),
            deadline: Duration::from_secs_f64(args.timeout_s),
        },
        jobs,
        midway,
    )?;
    let wall_s = started.elapsed().as_secs_f64();
    // The manager leaves by itself once the run is complete and its
    // workers are gone; one that does not is stopped.
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let mut p = proc.lock().unwrap();
        if p.child.try_wait()?.is_some() {
            break;
        }
        if Instant::now() > until {
            eprintln!("control plane: the manager did not leave; stopping it");
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(p.child.id().to_string())
                .status();
            p.child.wait()?;
            break;
        }
        drop(p);
        std::thread::sleep(Duration::from_millis(100));
    }
    watching.store(false, Ordering::Relaxed);
    let _ = watcher.join();
    let manager_cpu_s = *cpu_now.lock().unwrap();
    let manager_peak_rss = proc.lock().unwrap().peak_rss;
    let verdict = loadtest::check(&run_dir, &tally)?;
    let verify = Command::new(std::env::current_exe()?)
        .arg("verify")
        .arg(&run_dir)
        .output()?;
    if !verify.status.success() {
        eprintln!(
            "control plane: pedigree verify {}:\n{}{}",
            run_dir.display(),
            String::from_utf8_lossy(&verify.stdout),
            String::from_utf8_lossy(&verify.stderr)
        );
    }
    Ok(Row {
        workers,
        killed,
        wall_s,
        tally,
        manager_cpu_s,
        manager_peak_rss,
        verdict,
        verified: verify.status.success(),
    })
}

const HEADER: [&str; 17] = [
    "workers",
    "killed",
    "jobs",
    "wall_s",
    "claims_per_s",
    "claim_p50_ms",
    "claim_p99_ms",
    "upload_p50_ms",
    "upload_p99_ms",
    "report_p50_ms",
    "report_p99_ms",
    "unanswered",
    "manager_cpu_pct",
    "manager_peak_rss_mb",
    "store_mb",
    "lost_or_doubled",
    "verify",
];

fn fields(r: &Row) -> Vec<String> {
    let t = &r.tally;
    let ms = |xs: &[f64], q: f64| format!("{:.1}", 1e3 * quantile(xs, q));
    let claims = t.leases + t.waits;
    vec![
        r.workers.to_string(),
        if r.killed { "yes" } else { "no" }.into(),
        r.verdict.done.to_string(),
        format!("{:.1}", r.wall_s),
        format!("{:.0}", claims as f64 / r.wall_s),
        ms(&t.claim_s, 0.5),
        ms(&t.claim_s, 0.99),
        ms(&t.upload_s, 0.5),
        ms(&t.upload_s, 0.99),
        ms(&t.report_s, 0.5),
        ms(&t.report_s, 0.99),
        t.unanswered.to_string(),
        format!("{:.0}", 100.0 * r.manager_cpu_s / r.wall_s),
        format!("{:.0}", r.manager_peak_rss / 1e6),
        format!("{:.1}", r.verdict.store_bytes as f64 / 1e6),
        (r.verdict.lost.len() + r.verdict.doubled.len()).to_string(),
        if r.verified { "whole" } else { "FAILED" }.into(),
    ]
}

fn print_row(r: &Row, header: bool) {
    let width = |h: &str| h.len().max(6);
    if header {
        println!(
            "{}",
            HEADER
                .iter()
                .map(|h| format!("{h:>w$}", w = width(h)))
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    println!(
        "{}",
        fields(r)
            .iter()
            .zip(HEADER)
            .map(|(f, h)| format!("{f:>w$}", w = width(h)))
            .collect::<Vec<_>>()
            .join(" ")
    );
    for e in r.tally.errors.iter().chain(&r.tally.refused).take(3) {
        println!("    {e}");
    }
}

fn write_csv(path: &Path, rows: &[Row]) -> Result<()> {
    let mut f = std::fs::File::create(path).with_context(|| path.display().to_string())?;
    writeln!(f, "{}", HEADER.join(","))?;
    for r in rows {
        writeln!(f, "{}", fields(r).join(","))?;
    }
    Ok(())
}
