//! A tiny evolution as real processes, for the tests that run one (a
//! manager, workers, `pedigree evolve`), and the readers of its status.

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;

use super::pedigree;

/// These tests each run a whole evolution: one at a time on a small machine.
pub static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A child process killed when the test ends, pass or fail.
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Proc {
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Waits for exit (hang guard only) and returns the status.
    pub fn wait(&mut self, what: &str) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            if start.elapsed() > Duration::from_secs(600) {
                panic!("{what} did not exit; log:\n{}", read(&self.log));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

/// Waits for `second` and asserts that it was refused as a second live
/// `role` of the run, naming the first one's pid.
pub fn assert_refused_as_second(mut second: Proc, role: &str, first_pid: u32) {
    assert!(!second.wait(&format!("a second {role}")).success());
    let refusal = read(&second.log);
    assert!(
        refusal.contains(&format!("already has a live {role}"))
            && refusal.contains(&format!("pid {first_pid}")),
        "{refusal}"
    );
}

pub fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

/// `pedigree ARGS`, logging to `log`.
pub fn spawn(args: &[&str], log: &Path) -> Proc {
    let mut cmd = pedigree();
    cmd.args(args);
    spawn_command(cmd, log)
}

/// `cmd` with stdin closed and its output in `log`, killed when dropped.
pub fn spawn_command(mut cmd: std::process::Command, log: &Path) -> Proc {
    let f = std::fs::File::create(log).unwrap();
    let child = cmd
        .stdin(Stdio::null())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap();
    Proc {
        child,
        log: log.to_path_buf(),
    }
}

pub struct Run {
    pub dir: tempfile::TempDir,
    pub name: String,
    pub port: u16,
    pub config: PathBuf,
}

/// The knobs of a tiny evolution that its tests turn; the rest (two gen-0
/// terrains, 16-unit networks, 4 steps per env, 1 s episodes) is fixed.
pub struct Tiny<'a> {
    pub name: &'a str,
    pub seed: u64,
    pub port: u16,
    /// Learner iterations a job.
    pub iterations: u64,
    /// TOML lines under `[limits]` (after `max_generations`).
    pub limits: &'a str,
    /// TOML spliced into the top of the file.
    pub extra: &'a str,
    pub max_generations: u32,
    pub lease_s: f64,
    pub max_attempts: u32,
    pub checkpoint_every: u64,
}

impl Tiny<'_> {
    /// The evolution config file's text.
    pub fn toml(&self) -> String {
        let Tiny {
            name,
            seed,
            port,
            iterations,
            limits,
            extra,
            max_generations,
            lease_s,
            max_attempts,
            checkpoint_every,
        } = self;
        format!(
            r#"
name = "{name}"
seed = {seed}
{extra}
[control]
listen = "tls/127.0.0.1:{port}"
[pool]
master_threshold = 0.0
candidates = 2
mc_low = 0.0
mc_high = 100.0
max_active = 4
[[pool.terrains]]
kind = "flat"
difficulty = 0.0
[[pool.terrains]]
kind = "rough"
difficulty = 0.5
[limits]
max_generations = {max_generations}
{limits}
[policy]
specialists_on_new_terrains = false
[evaluation]
rungs = 2
envs_per_rung = 1
max_distance = 2.0
[jobs]
# Shorter than most jobs: only progress keeps a lease alive.
lease_s = {lease_s}
progress_s = 0.5
envs_per_sim = 4
max_attempts = {max_attempts}
[specialist]
schedule = {{ kind = "constant", weight = 0.0 }}
budget = {{ iterations = {iterations} }}
[child]
schedule = {{ kind = "exp", lambda = 0.9 }}
budget = {{ iterations = {iterations} }}
[job]
threads = 1
checkpoint_every = {checkpoint_every}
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
        )
    }
}

impl Run {
    /// A run of the tiny evolution `tiny` describes.
    pub fn from_tiny(tiny: &Tiny) -> Run {
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join(format!("{}.toml", tiny.name));
        std::fs::write(&config, tiny.toml()).unwrap();
        Run {
            dir,
            name: tiny.name.into(),
            port: tiny.port,
            config,
        }
    }

    /// A tiny evolution ([`Tiny`]) of one generation, seed 1, with 5 s
    /// leases and 2 attempts a job; `extra` is TOML spliced into the top of
    /// the file.
    pub fn new(name: &str, port: u16, iterations: u64, limits: &str, extra: &str) -> Run {
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join(format!("{name}.toml"));
        let tiny = Tiny {
            name,
            seed: 1,
            port,
            iterations,
            limits,
            extra,
            max_generations: 1,
            lease_s: 5.0,
            max_attempts: 2,
            checkpoint_every: 1000,
        };
        std::fs::write(&config, tiny.toml()).unwrap();
        Run {
            dir,
            name: name.into(),
            port,
            config,
        }
    }

    pub fn out(&self) -> PathBuf {
        self.dir.path().join("runs")
    }

    pub fn run_dir(&self) -> PathBuf {
        self.out().join(&self.name)
    }

    pub fn manager(&self, log: &str) -> Proc {
        spawn(
            &[
                "manager",
                self.config.to_str().unwrap(),
                "--out",
                self.out().to_str().unwrap(),
            ],
            &self.dir.path().join(log),
        )
    }

    /// The run's worker credentials, once the manager has made them
    /// (waited for: it makes them as it starts).
    pub fn worker_credentials(&self) -> PathBuf {
        let creds = self.run_dir().join("credentials/worker");
        let deadline = Instant::now() + Duration::from_secs(30);
        while !creds.join("worker.key").exists() {
            assert!(Instant::now() < deadline, "the manager made no credentials");
            std::thread::sleep(Duration::from_millis(50));
        }
        creds
    }

    /// A worker with the run's credentials.
    pub fn worker(&self, id: &str, extra: &[&str]) -> Proc {
        let endpoint = format!("tls/127.0.0.1:{}", self.port);
        let creds = self.worker_credentials();
        let own = [
            "--credentials",
            creds.to_str().unwrap(),
            "--progress-s",
            "0.5",
        ];
        self.worker_at(id, &endpoint, &[&own[..], extra].concat())
    }

    /// A worker of this run dialling `endpoint` with nothing but `extra`
    /// for its security (credentials or a zenoh config of its own).
    pub fn worker_at(&self, id: &str, endpoint: &str, extra: &[&str]) -> Proc {
        let dir = self.worker_dir(id);
        let mut args = vec![
            "worker",
            "--run",
            &self.name,
            "--connect",
            endpoint,
            "--id",
            id,
            "--dir",
            dir.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        spawn(&args, &self.dir.path().join(format!("worker-{id}.log")))
    }

    /// `pedigree evolve` of the run's config, logging to `log`.
    pub fn evolve(&self, log: &str) -> Proc {
        self.evolve_with(log, &[], &[])
    }

    /// `pedigree evolve` with `extra` arguments and environment `envs`.
    pub fn evolve_with(&self, log: &str, extra: &[&str], envs: &[(&str, &Path)]) -> Proc {
        let out = self.out();
        let mut args = vec![
            "evolve",
            self.config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let mut cmd = pedigree();
        cmd.args(&args).envs(envs.iter().copied());
        spawn_command(cmd, &self.dir.path().join(log))
    }

    pub fn worker_dir(&self, id: &str) -> PathBuf {
        self.dir.path().join("workers").join(id)
    }

    /// `pedigree status --json`, or `None` before the store exists.
    pub fn status(&self) -> Option<Value> {
        let out = pedigree()
            .arg("status")
            .arg(self.run_dir())
            .arg("--json")
            .output()
            .unwrap();
        if !out.status.success() {
            return None;
        }
        serde_json::from_slice(&out.stdout).ok()
    }

    /// Polls the status until `pred` holds (hang guard: 10 minutes).
    pub fn wait_for(&self, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        let start = Instant::now();
        loop {
            if let Some(s) = self.status() {
                if pred(&s) {
                    return s;
                }
            }
            if start.elapsed() > Duration::from_secs(600) {
                panic!("timed out waiting for {what}; status: {:?}", self.status());
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

pub fn species(s: &Value) -> &Vec<Value> {
    s["species"].as_array().unwrap()
}

pub fn jobs(s: &Value) -> &Vec<Value> {
    s["jobs"].as_array().unwrap()
}

/// The id of a job leased to `worker`, if any.
pub fn leased_to(s: &Value, worker: &str) -> Option<i64> {
    jobs(s)
        .iter()
        .find(|j| j["state"] == "leased" && j["worker"] == worker)
        .and_then(|j| j["id"].as_i64())
}

impl Run {
    /// Waits until `worker` holds a job; returns its id.
    pub fn wait_for_lease(&self, worker: &str) -> i64 {
        let s = self.wait_for(&format!("{worker} to hold a job"), |s| {
            leased_to(s, worker).is_some()
        });
        leased_to(&s, worker).unwrap()
    }
}

impl Run {
    /// After a run of `species` species in which `late`'s lease of job
    /// `victim` ended: its late result was refused, made no species, and
    /// `winner` did the job.
    pub fn assert_late_result_refused(
        &self,
        late: &Proc,
        victim: i64,
        winner: &str,
        species: usize,
    ) {
        let log = read(&late.log);
        assert!(
            // Refused as stale, as not leased or, once the winner is done,
            // as not counted: whichever the late result met.
            log.contains("refused")
                && ["stale", "not leased", "not counted"]
                    .iter()
                    .any(|why| log.contains(why)),
            "{log}"
        );
        let s = self.status().unwrap();
        assert_eq!(s["complete"], true, "{s:#}");
        assert_eq!(
            self::species(&s).len(),
            species,
            "the late result made no species: {s:#}"
        );
        let j = jobs(&s).iter().find(|j| j["id"] == victim).unwrap();
        assert_eq!(j["worker"], winner, "{j:#}");
    }
}

/// Every species scored on every active terrain.
pub fn matrix_complete(s: &Value) -> bool {
    let active: Vec<String> = s["terrains"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["status"] == "active")
        .map(|t| format!("t{}", t["id"]))
        .collect();
    species(s)
        .iter()
        .all(|sp| active.iter().all(|t| sp["scores"].get(t).is_some()))
}
