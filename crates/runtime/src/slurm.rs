//! Workers placed by Slurm: `pedigree evolve|sweep --slurm` submits one
//! `sbatch` array job of `pedigree worker`s (the script
//! `launch/slurm-worker.sbatch`, built in), follows its tasks with `squeue`
//! and cancels it with `scancel`. The manager stays the run's scheduler;
//! Slurm only decides where the workers run. Submissions are recorded in
//! `<run>/slurm/jobs.json` so `pedigree status` can show their tasks.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{anyhow, bail, Context, Result};
use pedigree_evo::config::ClusterConfig;
use pedigree_proto::commands::{Command as _, WorkerArgs};
use serde::{Deserialize, Serialize};

/// The batch script every array task runs (`launch/slurm-worker.sbatch`).
pub const WORKER_SCRIPT: &str = include_str!("../../../launch/slurm-worker.sbatch");

/// One submitted array job, as `<run>/slurm/jobs.json` records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    /// Slurm's job id of the array.
    pub job_id: String,
    /// Its tasks (workers).
    pub workers: usize,
    /// Seconds since the Unix epoch.
    pub submitted_at: f64,
}

/// One array task as `squeue` reports it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Task {
    /// `<job>_<index>`.
    pub id: String,
    /// Its index in the array.
    pub index: usize,
    /// Slurm's state (`PENDING`, `RUNNING`, `COMPLETING`, …).
    pub state: String,
    /// The node it runs on (empty while pending).
    pub node: String,
    /// Why it waits (`Resources`, `Priority`, …; `None` when running).
    pub reason: String,
}

impl Task {
    /// The worker id the task's `pedigree worker` has.
    pub fn worker_id(&self) -> String {
        worker_id(&self.id)
    }

    /// Its state for a person: `RUNNING on node1`, `PENDING (Resources)`.
    pub fn describe(&self) -> String {
        match (self.node.as_str(), self.reason.as_str()) {
            ("", "" | "None") => self.state.clone(),
            ("", r) => format!("{} ({r})", self.state),
            (n, _) => format!("{} on {n}", self.state),
        }
    }
}

/// The worker id of array task `<job>_<index>` (as the batch script sets it).
pub fn worker_id(task: &str) -> String {
    format!("slurm-{task}")
}

/// The `sbatch` command line that submits `workers` array tasks of the
/// batch script `script` for the run in `run_dir`, each a `pedigree
/// worker` with `worker`'s arguments (its `id` and `dir` are the script's).
pub fn sbatch_argv(
    cluster: &ClusterConfig,
    workers: usize,
    run_dir: &Path,
    script: &Path,
    worker: &WorkerArgs,
) -> Vec<OsString> {
    let mut argv: Vec<OsString> = vec![
        "--parsable".into(),
        format!("--job-name=pedigree-{}", worker.run).into(),
        format!("--array=0-{}", workers.saturating_sub(1)).into(),
        format!("--cpus-per-task={}", cluster.worker_cpus).into(),
    ];
    let mut out = OsString::from("--output=");
    out.push(run_dir.join("logs").join("slurm-%A_%a.log"));
    argv.push(out);
    let mut chdir = OsString::from("--chdir=");
    chdir.push(run_dir);
    argv.push(chdir);
    if cluster.worker_gpus > 0 {
        argv.push(format!("--gres=gpu:{}", cluster.worker_gpus).into());
    }
    if let Some(p) = &cluster.partition {
        argv.push(format!("--partition={p}").into());
    }
    if let Some(t) = &cluster.time {
        argv.push(format!("--time={t}").into());
    }
    argv.extend(cluster.sbatch_args.iter().map(OsString::from));
    argv.push(script.into());
    let mut worker = worker.clone();
    worker.id = None;
    worker.dir = None;
    // `pedigree worker`'s arguments, without the subcommand's own name.
    argv.extend(worker.argv().into_iter().skip(1));
    argv
}

/// The endpoint workers dial for a manager listening on `listen`: the
/// same, with an unspecified address replaced by this host's name.
pub fn connect_endpoint(listen: &str) -> String {
    let (proto, address) = listen.split_once('/').unwrap_or(("tls", listen));
    let host = crate::control::host_name();
    for any in ["0.0.0.0:", "[::]:"] {
        if let Some(port) = address.strip_prefix(any) {
            return format!("{proto}/{host}:{port}");
        }
    }
    listen.to_string()
}

/// True when `connect` can only be reached from this host.
pub fn is_loopback(connect: &str) -> bool {
    let address = connect.split_once('/').map_or(connect, |(_, a)| a);
    ["127.", "localhost:", "[::1]:"]
        .iter()
        .any(|p| address.starts_with(p))
}

/// Runs a Slurm client command; its stderr names what went wrong.
fn slurm(program: &str, args: &[OsString], envs: &[(&str, OsString)]) -> Result<String> {
    let out = Command::new(program)
        .args(args)
        .envs(envs.iter().map(|(k, v)| (k, v)))
        .output()
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => anyhow!(
                "`{program}` is not on PATH: run on a Slurm login node (or install Slurm's clients)"
            ),
            _ => anyhow!("{program}: {e}"),
        })?;
    if !out.status.success() {
        bail!(
            "{program} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Submits the run's workers: writes the batch script to
/// `<run>/slurm/worker.sbatch`, runs `sbatch` and records the submission.
pub fn submit(
    cluster: &ClusterConfig,
    workers: usize,
    run_dir: &Path,
    binary: &Path,
    worker: &WorkerArgs,
) -> Result<Submission> {
    let dir = run_dir.join("slurm");
    std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
    let script = dir.join("worker.sbatch");
    std::fs::write(&script, WORKER_SCRIPT).with_context(|| script.display().to_string())?;
    let argv = sbatch_argv(cluster, workers, run_dir, &script, worker);
    let envs = [
        ("PEDIGREE_BIN", binary.as_os_str().to_owned()),
        (
            "PEDIGREE_WORKERS_DIR",
            run_dir.join("workers").into_os_string(),
        ),
    ];
    let out = slurm("sbatch", &argv, &envs)?;
    // `--parsable` prints `<job id>[;<cluster>]`.
    let job_id = out
        .trim()
        .split(';')
        .next()
        .filter(|id| !id.is_empty() && id.bytes().all(|b| b.is_ascii_digit()))
        .ok_or_else(|| anyhow!("sbatch printed `{}`, not a job id", out.trim()))?
        .to_string();
    let submission = Submission {
        job_id,
        workers,
        submitted_at: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64()),
    };
    // Unrecorded, the array could not be followed or cancelled: cancel it.
    let recorded = submissions(run_dir).and_then(|mut all| {
        all.push(submission.clone());
        write_submissions(run_dir, &all)
    });
    if let Err(e) = recorded {
        let _ = cancel(&submission.job_id);
        return Err(e.context(format!(
            "recording Slurm job {} (cancelled it)",
            submission.job_id
        )));
    }
    Ok(submission)
}

fn jobs_file(run_dir: &Path) -> PathBuf {
    run_dir.join("slurm").join("jobs.json")
}

/// The submissions recorded for the run in `run_dir` (none when it never
/// used Slurm).
pub fn submissions(run_dir: &Path) -> Result<Vec<Submission>> {
    let path = jobs_file(run_dir);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text).with_context(|| path.display().to_string()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(anyhow!("{}: {e}", path.display())),
    }
}

fn write_submissions(run_dir: &Path, all: &[Submission]) -> Result<()> {
    let path = jobs_file(run_dir);
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(all)?)
        .and_then(|()| std::fs::rename(&tmp, &path))
        .with_context(|| path.display().to_string())
}

/// The live tasks of array job `job_id` (a finished task is not listed).
pub fn tasks(job_id: &str) -> Result<Vec<Task>> {
    let args: Vec<OsString> = ["-h", "-r", "-j", job_id, "-o", "%i|%T|%N|%r"]
        .iter()
        .map(OsString::from)
        .collect();
    match slurm("squeue", &args, &[]) {
        Ok(out) => parse_squeue(job_id, &out),
        // Once Slurm has forgotten a finished job, asking for it is an error.
        Err(e) if e.to_string().contains("Invalid job id") => Ok(Vec::new()),
        Err(e) => Err(e),
    }
}

/// Reads `squeue -h -r -o '%i|%T|%N|%r'` lines of array job `job_id`,
/// leaving out tasks in a final state.
pub fn parse_squeue(job_id: &str, out: &str) -> Result<Vec<Task>> {
    const FINAL: [&str; 10] = [
        "COMPLETED",
        "CANCELLED",
        "FAILED",
        "TIMEOUT",
        "PREEMPTED",
        "NODE_FAIL",
        "BOOT_FAIL",
        "DEADLINE",
        "OUT_OF_MEMORY",
        "REVOKED",
    ];
    let mut tasks = Vec::new();
    for line in out.lines().filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = line.trim().split('|').collect();
        let [id, state, node, reason] = f[..] else {
            bail!("squeue printed `{line}`, not `id|state|node|reason`");
        };
        let Some(index) = id
            .strip_prefix(job_id)
            .and_then(|r| r.strip_prefix('_'))
            .and_then(|i| i.parse().ok())
        else {
            continue;
        };
        if FINAL.contains(&state) {
            continue;
        }
        tasks.push(Task {
            id: id.to_string(),
            index,
            state: state.to_string(),
            node: node.to_string(),
            reason: reason.to_string(),
        });
    }
    tasks.sort_by_key(|t| t.index);
    Ok(tasks)
}

/// Cancels array job `job_id` (every task gets SIGTERM: its worker gives
/// its job back; SIGKILL follows after Slurm's KillWait).
pub fn cancel(job_id: &str) -> Result<()> {
    slurm("scancel", &[OsString::from(job_id)], &[]).map(|_| ())
}

/// Cancels every array recorded for the run in `run_dir` that still has
/// live tasks. Called only under the run's evolve lock, so such an array is
/// a leftover of an evolve that was killed before it could cancel it; its
/// workers get SIGTERM and give their jobs back. What cannot be checked is
/// said, not fatal: the run may have moved to a host without Slurm.
pub fn cancel_leftovers(run_dir: &Path, what: &str) {
    let recorded = match submissions(run_dir) {
        Ok(all) => all,
        Err(e) => {
            eprintln!("{what}: warning: cannot read the run's Slurm submissions: {e:#}");
            return;
        }
    };
    for s in recorded {
        match tasks(&s.job_id) {
            Ok(live) if live.is_empty() => {}
            Ok(live) => match cancel(&s.job_id) {
                Ok(()) => eprintln!(
                    "{what}: cancelled Slurm job {} ({} live task(s)), left by an earlier {what} of this run that did not stop",
                    s.job_id,
                    live.len()
                ),
                Err(e) => eprintln!(
                    "{what}: warning: Slurm job {} of an earlier {what} still has {} task(s) and could not be cancelled ({e:#}): `scancel {}`",
                    s.job_id,
                    live.len(),
                    s.job_id
                ),
            },
            Err(e) => eprintln!(
                "{what}: warning: cannot ask Slurm about job {} of an earlier {what} ({e:#}); if it still runs, `scancel {}`",
                s.job_id, s.job_id
            ),
        }
    }
}

/// Lines for `pedigree status`: each recorded submission and its live
/// tasks, or why they cannot be read.
pub fn status_lines(run_dir: &Path) -> Result<Vec<String>> {
    let mut lines = Vec::new();
    for s in submissions(run_dir)? {
        match tasks(&s.job_id) {
            Ok(t) if t.is_empty() => lines.push(format!(
                "slurm job {} ({} workers): no task left",
                s.job_id, s.workers
            )),
            Ok(t) => {
                lines.push(format!(
                    "slurm job {} ({} workers): {} live",
                    s.job_id,
                    s.workers,
                    t.len()
                ));
                for task in t {
                    lines.push(format!(
                        "  {:<12} {:<18} {}",
                        task.id,
                        task.worker_id(),
                        task.describe()
                    ));
                }
            }
            Err(e) => lines.push(format!("slurm job {}: {e:#}", s.job_id)),
        }
    }
    Ok(lines)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn worker() -> WorkerArgs {
        WorkerArgs {
            run: pedigree_proto::Name::new("q").unwrap(),
            connect: "tls/login1:7447".into(),
            credentials: Some("/runs/q/credentials/worker".into()),
            zenoh_config: None,
            dir: Some("/ignored".into()),
            id: Some(pedigree_proto::Name::new("ignored").unwrap()),
            max_jobs: None,
            manager_timeout_s: 60.0,
            progress_s: 2.0,
            metrics: Default::default(),
        }
    }

    #[test]
    fn sbatch_asks_for_an_array_with_the_workers_resources() {
        let cluster = ClusterConfig {
            partition: Some("gpu".into()),
            worker_cpus: 8,
            worker_gpus: 1,
            time: Some("04:00:00".into()),
            sbatch_args: vec!["--account=lab".into()],
            ..ClusterConfig::default()
        };
        let argv = sbatch_argv(
            &cluster,
            3,
            Path::new("/runs/q"),
            Path::new("/runs/q/slurm/worker.sbatch"),
            &worker(),
        );
        let text: Vec<String> = argv.iter().map(|a| a.to_string_lossy().into()).collect();
        let script = text
            .iter()
            .position(|a| a == "/runs/q/slurm/worker.sbatch")
            .unwrap();
        let (options, worker_args) = text.split_at(script);
        for want in [
            "--parsable",
            "--array=0-2",
            "--cpus-per-task=8",
            "--gres=gpu:1",
            "--partition=gpu",
            "--time=04:00:00",
            "--account=lab",
            "--output=/runs/q/logs/slurm-%A_%a.log",
            "--chdir=/runs/q",
            "--job-name=pedigree-q",
        ] {
            assert!(options.contains(&want.to_string()), "{want} in {options:?}");
        }
        // The worker's own arguments follow the script; id and dir are its.
        assert_eq!(worker_args[1], "--run");
        assert!(worker_args.contains(&"tls/login1:7447".to_string()));
        assert!(!worker_args.iter().any(|a| a == "--id" || a == "--dir"));
        let no_gpu = sbatch_argv(
            &ClusterConfig::default(),
            1,
            Path::new("/r"),
            Path::new("/s"),
            &worker(),
        );
        assert!(!no_gpu
            .iter()
            .any(|a| a.to_string_lossy().starts_with("--gres")));
    }

    #[test]
    fn squeue_lines_become_live_tasks() {
        let out = "12_1|PENDING||Resources\n12_0|RUNNING|node1|None\n12_2|COMPLETED|node1|None\n13_0|RUNNING|n|None\n";
        let t = parse_squeue("12", out).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(
            (t[0].index, t[0].describe()),
            (0, "RUNNING on node1".into())
        );
        assert_eq!(t[1].describe(), "PENDING (Resources)");
        assert_eq!(t[0].worker_id(), "slurm-12_0");
        assert!(parse_squeue("12", "garbage").is_err());
        assert!(parse_squeue("12", "").unwrap().is_empty());
    }

    #[test]
    fn workers_dial_this_host_when_the_manager_listens_everywhere() {
        let host = crate::control::host_name();
        assert_eq!(
            connect_endpoint("tls/0.0.0.0:7447"),
            format!("tls/{host}:7447")
        );
        assert_eq!(connect_endpoint("tls/10.1.2.3:7447"), "tls/10.1.2.3:7447");
        assert!(is_loopback("tls/127.0.0.1:7447"));
        assert!(!is_loopback("tls/10.0.0.1:7447"));
    }

    #[test]
    fn the_batch_script_runs_the_worker_under_its_task_id() {
        assert!(WORKER_SCRIPT.starts_with("#!/usr/bin/env bash"));
        assert!(WORKER_SCRIPT.contains("exec \"${PEDIGREE_BIN:-pedigree}\" worker --id \"$id\""));
    }
}
