//! The arguments of the subcommands one pedigree process starts in another
//! (`manager`, `worker`, …): the binary parses them with these clap
//! structs, and a parent process builds the child's argv from the same
//! struct with [`Command::argv`], so a renamed flag breaks a unit test
//! (each struct's round trip), not a run.

use std::ffi::OsString;
use std::path::PathBuf;

use crate::{MetricsAddr, Name, TerrainGenome};

/// A subcommand whose argv a process builds for another.
pub trait Command: clap::Args + clap::FromArgMatches + Sized {
    /// The subcommand's name (`pedigree <NAME> …`).
    const NAME: &'static str;

    /// The arguments after the binary: the subcommand's name first.
    fn argv(&self) -> Vec<OsString>;
}

/// Builds an argv flag by flag.
#[derive(Debug, Default)]
pub struct Argv(Vec<OsString>);

impl Argv {
    /// An argv starting with `name`.
    pub fn new(name: &str) -> Argv {
        Argv(vec![name.into()])
    }

    /// A positional argument.
    pub fn arg(mut self, value: impl Into<OsString>) -> Argv {
        self.0.push(value.into());
        self
    }

    /// `flag value`.
    pub fn opt(mut self, flag: &str, value: impl Into<OsString>) -> Argv {
        self.0.push(flag.into());
        self.0.push(value.into());
        self
    }

    /// `flag value` when there is a value.
    pub fn opt_some(self, flag: &str, value: Option<impl Into<OsString>>) -> Argv {
        match value {
            Some(v) => self.opt(flag, v),
            None => self,
        }
    }

    /// `flag` when `on`.
    pub fn flag(mut self, flag: &str, on: bool) -> Argv {
        if on {
            self.0.push(flag.into());
        }
        self
    }

    /// The argv.
    pub fn build(self) -> Vec<OsString> {
        self.0
    }
}

/// Parses `argv` (as built by [`Command::argv`]) back into its struct.
pub fn parse<C: Command>(argv: &[OsString]) -> Result<C, clap::Error> {
    let cmd = C::augment_args(clap::Command::new(C::NAME).no_binary_name(true));
    let matches = cmd.try_get_matches_from(argv.iter().skip(1))?;
    C::from_arg_matches(&matches)
}

/// How long a worker waits for a manager by default, seconds.
pub const DEFAULT_MANAGER_TIMEOUT_S: f64 = 600.0;

fn text(v: impl ToString) -> OsString {
    v.to_string().into()
}

/// Where a long-lived process serves its metrics for Prometheus: shared by
/// `manager`, `worker`, `launch`, `learn`, `sim` and `expert`, and passed on
/// by each to the processes it starts, so one range serves a whole tree.
#[derive(clap::Args, Debug, Clone, PartialEq, Default)]
pub struct MetricsArgs {
    /// Serve Prometheus metrics at http://ADDR/metrics: HOST:PORT, or
    /// HOST:FIRST-LAST for the first free port of a range (the processes
    /// this one starts take theirs from the same range). Off by default.
    #[arg(long, value_name = "ADDR")]
    pub metrics_addr: Option<MetricsAddr>,
    /// Write a Prometheus file_sd target file for each endpoint into this
    /// folder (`<role>-<id>-<pid>.json`, removed when the process exits).
    /// Needs an address (this flag's, or for `launch` the job's).
    #[arg(long, value_name = "DIR")]
    pub metrics_targets: Option<PathBuf>,
}

impl MetricsArgs {
    /// Appends the flags that are set.
    pub fn push(&self, argv: Argv) -> Argv {
        argv.opt_some("--metrics-addr", self.metrics_addr.map(text))
            .opt_some("--metrics-targets", self.metrics_targets.as_ref())
    }

    /// These, with `addr` in place of a missing address (a config's).
    pub fn or_addr(&self, addr: Option<MetricsAddr>) -> MetricsArgs {
        MetricsArgs {
            metrics_addr: self.metrics_addr.or(addr),
            metrics_targets: self.metrics_targets.clone(),
        }
    }
}

/// Arguments of `pedigree manager`.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct ManagerArgs {
    /// Evolution config; restarting with the same config resumes the run.
    pub config: PathBuf,
    /// Where run folders go.
    #[arg(long, default_value = "runs")]
    pub out: PathBuf,
    /// zenoh endpoint to listen on, e.g. tls/0.0.0.0:7447 for workers on
    /// other hosts (default: the config's `control.listen`, loopback).
    #[arg(long)]
    pub listen: Option<String>,
    /// CONFIG is a sweep (as `pedigree sweep` starts it).
    #[arg(long)]
    pub sweep: bool,
    /// Prometheus metrics endpoint.
    #[command(flatten)]
    pub metrics: MetricsArgs,
}

impl Command for ManagerArgs {
    const NAME: &'static str = "manager";
    fn argv(&self) -> Vec<OsString> {
        let argv = Argv::new(Self::NAME)
            .arg(&self.config)
            .opt("--out", &self.out)
            .opt_some("--listen", self.listen.as_ref())
            .flag("--sweep", self.sweep);
        self.metrics.push(argv).build()
    }
}

/// Arguments of `pedigree worker`.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct WorkerArgs {
    /// The run's name (the config's `name`).
    #[arg(long)]
    pub run: Name,
    /// The manager's zenoh endpoint (`tcp/…` only for a manager with
    /// `control.auth = "none"`).
    #[arg(long, default_value = "tls/127.0.0.1:7447")]
    pub connect: String,
    /// The run's worker credentials (ca.pem, worker.pem, worker.key), as
    /// the manager made them in `<run>/credentials/worker`; default
    /// runs/<run>/credentials/worker.
    #[arg(long)]
    pub credentials: Option<PathBuf>,
    /// A zenoh config file (JSON5) for TLS of your own
    /// (`launch/make-certs`), instead of the run's credentials.
    #[arg(long, conflicts_with = "credentials")]
    pub zenoh_config: Option<PathBuf>,
    /// This worker's folder (blob cache, job folders); default
    /// runs/<run>/workers/<id>.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Worker id (default: <host>-<pid>).
    #[arg(long)]
    pub id: Option<Name>,
    /// Exit after this many jobs.
    #[arg(long)]
    pub max_jobs: Option<usize>,
    /// Give up when no manager answers for this long, seconds.
    #[arg(long, default_value_t = DEFAULT_MANAGER_TIMEOUT_S)]
    pub manager_timeout_s: f64,
    /// Seconds between progress messages (keep well under the lease).
    #[arg(long, default_value_t = 2.0)]
    pub progress_s: f64,
    /// Prometheus metrics endpoint.
    #[command(flatten)]
    pub metrics: MetricsArgs,
}

impl Command for WorkerArgs {
    const NAME: &'static str = "worker";
    fn argv(&self) -> Vec<OsString> {
        let argv = Argv::new(Self::NAME)
            .opt("--run", &self.run)
            .opt("--connect", &self.connect)
            .opt_some("--credentials", self.credentials.as_ref())
            .opt_some("--zenoh-config", self.zenoh_config.as_ref())
            .opt_some("--dir", self.dir.as_ref())
            .opt_some("--id", self.id.as_ref())
            .opt_some("--max-jobs", self.max_jobs.map(text))
            .opt("--manager-timeout-s", text(self.manager_timeout_s))
            .opt("--progress-s", text(self.progress_s));
        self.metrics.push(argv).build()
    }
}

/// Overrides shared by the commands that run a learner (`train`,
/// `launch`, `learn`).
#[derive(clap::Args, Debug, Clone, PartialEq, Default)]
pub struct RunArgs {
    /// Continue the run from its latest checkpoint, or from the manifest given.
    #[arg(long, num_args = 0..=1, default_missing_value = "latest")]
    pub resume: Option<String>,
    /// `cpu`, or `cuda` (refused when no GPU is visible).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Override `budget.iterations`.
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Override `budget.max_minutes`.
    #[arg(long)]
    pub max_minutes: Option<f64>,
}

impl RunArgs {
    fn push(&self, argv: Argv) -> Argv {
        // `--resume=VALUE`: the flag's value is optional, so it is glued on.
        let argv = match &self.resume {
            Some(r) => argv.arg(format!("--resume={r}")),
            None => argv,
        };
        argv.opt("--device", &self.device)
            .opt_some("--iterations", self.iterations.map(text))
            .opt_some("--max-minutes", self.max_minutes.map(text))
    }
}

/// Arguments of `pedigree launch`.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct LaunchArgs {
    /// Job file (TOML) with its `[graph]`.
    pub config: PathBuf,
    /// Job name for the services and the job folder (default: the file's `name`).
    #[arg(long)]
    pub job: Option<Name>,
    /// Where run folders go: `<out>/<name>/jobs/<job>/`.
    #[arg(long, default_value = "runs")]
    pub out: PathBuf,
    /// Learner overrides.
    #[command(flatten)]
    pub run: RunArgs,
    /// Prometheus metrics endpoint.
    #[command(flatten)]
    pub metrics: MetricsArgs,
}

impl Command for LaunchArgs {
    const NAME: &'static str = "launch";
    fn argv(&self) -> Vec<OsString> {
        let argv = Argv::new(Self::NAME)
            .arg(&self.config)
            .opt_some("--job", self.job.as_ref())
            .opt("--out", &self.out);
        self.metrics.push(self.run.push(argv)).build()
    }
}

/// Arguments of `pedigree ipc clean` (run by a worker after an attempt
/// whose launcher did not clean up after itself). The argv starts at
/// `clean`: the caller puts `ipc` before it.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct IpcCleanArgs {
    /// Also remove every service of this job that no live process uses
    /// (only when none of the job's processes can be starting).
    #[arg(long)]
    pub job: Option<Name>,
    /// With `--job`: while live processes (still stopping) use some of its
    /// services, clean again until none does or this many seconds passed.
    #[arg(long, default_value_t = 0.0)]
    pub wait_s: f64,
}

impl Command for IpcCleanArgs {
    const NAME: &'static str = "clean";
    fn argv(&self) -> Vec<OsString> {
        Argv::new(Self::NAME)
            .opt_some("--job", self.job.as_ref())
            .opt("--wait-s", text(self.wait_s))
            .build()
    }
}

/// Arguments of `pedigree learn` (spawned by the launcher).
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct LearnArgs {
    /// Job file.
    pub config: PathBuf,
    /// Job name.
    #[arg(long)]
    pub job: Name,
    /// Job folder.
    #[arg(long)]
    pub dir: PathBuf,
    /// Sim actors to wait for before the first iteration.
    #[arg(long, default_value_t = 1)]
    pub expect_sims: usize,
    /// Learner overrides.
    #[command(flatten)]
    pub run: RunArgs,
    /// Prometheus metrics endpoint.
    #[command(flatten)]
    pub metrics: MetricsArgs,
}

impl Command for LearnArgs {
    const NAME: &'static str = "learn";
    fn argv(&self) -> Vec<OsString> {
        let argv = Argv::new(Self::NAME)
            .arg(&self.config)
            .opt("--job", &self.job)
            .opt("--dir", &self.dir)
            .opt("--expect-sims", text(self.expect_sims));
        self.metrics.push(self.run.push(argv)).build()
    }
}

/// How long an actor waits for its job's learner by default, seconds.
pub const DEFAULT_CONNECT_TIMEOUT_S: f64 = 60.0;

/// Arguments of `pedigree sim`.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct SimArgs {
    /// Job to join.
    #[arg(long)]
    pub job: Name,
    /// Actor id (default: this process's pid).
    #[arg(long)]
    pub id: Option<u32>,
    /// Envs in this actor.
    #[arg(long, default_value_t = 32)]
    pub envs: usize,
    /// Lanes the envs are split into, each joining as actor `id + k`: the
    /// actor steps one lane while the learner serves another.
    #[arg(long, default_value_t = 1)]
    pub lanes: usize,
    /// Terrains by kind or genome (`rough`, `rough:0.5`), matched against the job's.
    #[arg(long, num_args = 1..)]
    pub terrain: Vec<String>,
    /// Terrains as indices into the job's `env.terrains`, comma-separated.
    #[arg(long, default_value = "")]
    pub terrain_index: String,
    /// Job file (default: the one the running learner declares).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Env file replacing the job's `[env]` (a different observation layout is refused).
    #[arg(long)]
    pub env: Option<PathBuf>,
    /// Folder for this actor's metrics CSV (default: the job folder's metrics/).
    #[arg(long)]
    pub metrics_dir: Option<PathBuf>,
    /// Seconds to wait for the job's learner.
    #[arg(long, default_value_t = DEFAULT_CONNECT_TIMEOUT_S)]
    pub connect_timeout: f64,
    /// Prometheus metrics endpoint.
    #[command(flatten)]
    pub metrics: MetricsArgs,
}

impl Command for SimArgs {
    const NAME: &'static str = "sim";
    fn argv(&self) -> Vec<OsString> {
        let mut argv = Argv::new(Self::NAME)
            .opt("--job", &self.job)
            .opt_some("--id", self.id.map(text))
            .opt("--envs", text(self.envs))
            .opt("--lanes", text(self.lanes));
        for t in &self.terrain {
            argv = argv.opt("--terrain", t);
        }
        let argv = argv
            .opt("--terrain-index", &self.terrain_index)
            .opt_some("--config", self.config.as_ref())
            .opt_some("--env", self.env.as_ref())
            .opt_some("--metrics-dir", self.metrics_dir.as_ref())
            .opt("--connect-timeout", text(self.connect_timeout));
        self.metrics.push(argv).build()
    }
}

/// Arguments of `pedigree expert` (spawned by the launcher).
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct ExpertArgs {
    /// Job to serve.
    #[arg(long)]
    pub job: Name,
    /// Index in the job's `[[experts]]`.
    #[arg(long)]
    pub index: u32,
    /// Parent checkpoint.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Job terrain indices it labels, comma-separated.
    #[arg(long)]
    pub terrains: String,
    /// Folder for this actor's metrics CSV.
    #[arg(long)]
    pub metrics_dir: Option<PathBuf>,
    /// Seconds to wait for the job's learner.
    #[arg(long, default_value_t = DEFAULT_CONNECT_TIMEOUT_S)]
    pub connect_timeout: f64,
    /// Prometheus metrics endpoint.
    #[command(flatten)]
    pub metrics: MetricsArgs,
}

impl Command for ExpertArgs {
    const NAME: &'static str = "expert";
    fn argv(&self) -> Vec<OsString> {
        let argv = Argv::new(Self::NAME)
            .opt("--job", &self.job)
            .opt("--index", text(self.index))
            .opt("--checkpoint", &self.checkpoint)
            .opt("--terrains", &self.terrains)
            .opt_some("--metrics-dir", self.metrics_dir.as_ref())
            .opt("--connect-timeout", text(self.connect_timeout));
        self.metrics.push(argv).build()
    }
}

/// How `pedigree eval` measures the score.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// One episode per env from fixed treat distances; d* where the fitted
    /// success curve crosses ½.
    Ladder,
    /// PG-1's procedure: the curriculum run until the median d stops rising.
    Saturate,
}

/// Which actions `pedigree eval` scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Actions {
    /// The policy mean and sampled actions (the headline is the mean).
    Both,
    /// The policy mean only.
    Mean,
    /// Sampled actions only.
    Sampled,
}

/// A value enum as its command-line name.
fn value_name(v: &impl clap::ValueEnum) -> OsString {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
        .into()
}

/// Arguments of `pedigree eval`.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct EvalArgs {
    /// Checkpoint manifest, or a checkpoints folder (its latest.json).
    pub checkpoint: PathBuf,
    /// Terrains to evaluate on, as kind:difficulty[:seed] (default: the
    /// `terrains` of the `--env` file, which may carry full genomes).
    #[arg(long, num_args = 1..)]
    pub terrains: Vec<TerrainGenome>,
    /// Env config TOML for everything but terrains and env count (default:
    /// the embedded default, which is what `pedigree train` jobs start from).
    #[arg(long)]
    pub env: Option<PathBuf>,
    /// `ladder` (default) or `saturate`.
    #[arg(long, value_enum, default_value_t = Protocol::Ladder)]
    pub protocol: Protocol,
    /// `both`, `mean` or `sampled`.
    #[arg(long, value_enum, default_value_t = Actions::Both)]
    pub actions: Actions,
    /// Ladder: rungs, evenly spaced from the curriculum's d_min to `--max-distance`.
    #[arg(long, default_value_t = 16)]
    pub rungs: usize,
    /// Ladder: envs (one episode each) per rung.
    #[arg(long, default_value_t = 8)]
    pub envs_per_rung: usize,
    /// The longest treat distance scored, m (both protocols): beyond the
    /// training curriculum's d_max, on a map grown to hold it.
    #[arg(long, default_value_t = 40.0)]
    pub max_distance: f32,
    /// Saturate: envs per terrain.
    #[arg(long, default_value_t = 16)]
    pub envs: usize,
    /// Saturate: stop when the median d has set no new high for this many
    /// rounds (one round = one episode length of steps).
    #[arg(long, default_value_t = 5)]
    pub patience: usize,
    /// Saturate: at most this many rounds.
    #[arg(long, default_value_t = 60)]
    pub max_rounds: usize,
    /// Seed of the eval envs and of the sampled actions.
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the JSON to this file (atomically) instead of stdout.
    #[arg(long, requires = "json")]
    pub out: Option<PathBuf>,
    /// Score every checkpoint the run wrote, oldest first: CHECKPOINT is
    /// then its checkpoints folder or the run folder holding one. Shows
    /// whether the last checkpoint is typical of the run's last iterations.
    #[arg(long)]
    pub all_checkpoints: bool,
    /// With --all-checkpoints: only checkpoints whose iteration is a
    /// multiple of this (the last one always).
    #[arg(long, requires = "all_checkpoints", default_value_t = 1,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
    /// With --all-checkpoints: draw d* with its 95% interval against the
    /// iteration, per terrain, into this PNG.
    #[arg(long, requires = "all_checkpoints")]
    pub plot: Option<PathBuf>,
}

impl EvalArgs {
    /// `pedigree eval CHECKPOINT` with every other argument at its default.
    pub fn new(checkpoint: impl Into<PathBuf>) -> EvalArgs {
        let argv = Argv::new(Self::NAME).arg(checkpoint.into()).build();
        parse(&argv).expect("the defaults of `pedigree eval` parse")
    }
}

impl Command for EvalArgs {
    const NAME: &'static str = "eval";
    fn argv(&self) -> Vec<OsString> {
        let mut argv = Argv::new(Self::NAME).arg(&self.checkpoint);
        for t in &self.terrains {
            argv = argv.opt("--terrains", text(t));
        }
        argv = argv
            .opt_some("--env", self.env.as_ref())
            .opt("--protocol", value_name(&self.protocol))
            .opt("--actions", value_name(&self.actions))
            .opt("--rungs", text(self.rungs))
            .opt("--envs-per-rung", text(self.envs_per_rung))
            .opt("--max-distance", text(self.max_distance))
            .opt("--envs", text(self.envs))
            .opt("--patience", text(self.patience))
            .opt("--max-rounds", text(self.max_rounds))
            .opt("--seed", text(self.seed))
            .flag("--json", self.json)
            .opt_some("--out", self.out.as_ref())
            .flag("--all-checkpoints", self.all_checkpoints);
        if self.all_checkpoints {
            argv = argv
                .opt("--every", text(self.every))
                .opt_some("--plot", self.plot.as_ref());
        }
        argv.build()
    }
}

/// Arguments of `pedigree record`.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct RecordArgs {
    /// Checkpoint manifest (or its folder's latest.json); none: the zero
    /// policy (the default stance held by the joint controllers).
    pub checkpoint: Option<PathBuf>,
    /// The terrain, as kind:difficulty[:seed] (default: the --env file's
    /// one terrain, with all its knobs).
    #[arg(long)]
    pub terrain: Option<TerrainGenome>,
    /// Simulated seconds (episodes restart inside it after a fall or time-out).
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f32,
    /// Output folder (episode.json, index.html).
    #[arg(long, default_value = "runs/record")]
    pub out: PathBuf,
    /// Record these checkpoints side by side in one page (e.g. parent and
    /// child), on the same terrain and seed.
    #[arg(long, num_args = 1..)]
    pub compare: Vec<PathBuf>,
    /// Env seed (the same for every episode).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sample actions instead of taking the policy mean.
    #[arg(long)]
    pub stochastic: bool,
    /// Env config TOML (default: the embedded default); its terrains,
    /// env count and seed are replaced.
    #[arg(long)]
    pub env: Option<PathBuf>,
}

impl RecordArgs {
    /// `pedigree record CHECKPOINT` with every other argument at its default.
    pub fn new(checkpoint: impl Into<PathBuf>) -> RecordArgs {
        let argv = Argv::new(Self::NAME).arg(checkpoint.into()).build();
        parse(&argv).expect("the defaults of `pedigree record` parse")
    }
}

impl Command for RecordArgs {
    const NAME: &'static str = "record";
    fn argv(&self) -> Vec<OsString> {
        let mut argv = Argv::new(Self::NAME);
        if let Some(c) = &self.checkpoint {
            argv = argv.arg(c);
        }
        argv = argv
            .opt_some("--terrain", self.terrain.map(text))
            .opt("--seconds", text(self.seconds))
            .opt("--out", &self.out);
        for c in &self.compare {
            argv = argv.opt("--compare", c);
        }
        argv.opt("--seed", text(self.seed))
            .flag("--stochastic", self.stochastic)
            .opt_some("--env", self.env.as_ref())
            .build()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn name(text: &str) -> Name {
        Name::new(text).unwrap()
    }

    /// Every argv parses back into the struct it was built from.
    fn round_trip<C: Command + PartialEq + std::fmt::Debug>(args: C) {
        let argv = args.argv();
        assert_eq!(argv[0], C::NAME);
        let back: C = parse(&argv).unwrap_or_else(|e| panic!("{argv:?}: {e}"));
        assert_eq!(back, args, "{argv:?}");
    }

    #[test]
    fn job_graph_argv_round_trip() {
        let run = RunArgs {
            resume: Some("latest".into()),
            device: "cpu".into(),
            iterations: Some(7),
            max_minutes: Some(0.5),
        };
        round_trip(LaunchArgs {
            config: "configs/jobs/child.toml".into(),
            job: Some(name("s3")),
            out: "runs/q/workers/w0/jobs".into(),
            run: run.clone(),
            metrics: MetricsArgs {
                metrics_addr: Some("127.0.0.1:9100-9131".parse().unwrap()),
                metrics_targets: Some("runs/prometheus".into()),
            },
        });
        round_trip(LaunchArgs {
            config: "j.toml".into(),
            job: None,
            out: "runs".into(),
            run: RunArgs {
                device: "cpu".into(),
                ..RunArgs::default()
            },
            metrics: MetricsArgs::default(),
        });
        round_trip(LearnArgs {
            config: "/abs/j.toml".into(),
            job: name("j"),
            dir: "runs/j/jobs/j".into(),
            expect_sims: 4,
            run,
            metrics: MetricsArgs {
                metrics_addr: Some("[::1]:0".parse().unwrap()),
                metrics_targets: None,
            },
        });
        round_trip(SimArgs {
            job: name("j"),
            id: Some(3),
            envs: 8,
            lanes: 2,
            terrain: vec!["rough".into(), "flat:0.2".into()],
            terrain_index: "0,2".into(),
            config: Some("/abs/j.toml".into()),
            env: None,
            metrics_dir: Some("m".into()),
            connect_timeout: 5.5,
            metrics: MetricsArgs {
                metrics_addr: Some("0.0.0.0:9100".parse().unwrap()),
                metrics_targets: Some("t".into()),
            },
        });
        round_trip(ExpertArgs {
            job: name("j"),
            index: 1,
            checkpoint: "p/manifest.json".into(),
            terrains: "1".into(),
            metrics_dir: None,
            connect_timeout: DEFAULT_CONNECT_TIMEOUT_S,
            metrics: MetricsArgs::default(),
        });
    }

    #[test]
    fn eval_and_record_argv_round_trip() {
        let mut eval = EvalArgs::new("ck/latest.json");
        assert_eq!(eval.rungs, 16, "the defaults are clap's");
        round_trip(eval.clone());
        eval.terrains = vec!["rough:0.5:3".parse().unwrap(), "flat:0:0".parse().unwrap()];
        eval.env = Some("env.toml".into());
        eval.protocol = Protocol::Saturate;
        eval.actions = Actions::Sampled;
        eval.max_distance = 12.5;
        eval.json = true;
        eval.out = Some("score.json".into());
        round_trip(eval.clone());
        eval.all_checkpoints = true;
        eval.every = 20;
        eval.plot = Some("along.png".into());
        round_trip(eval);
        let mut record = RecordArgs::new("ck/manifest.json");
        round_trip(record.clone());
        record.terrain = Some("stairs_up:0.5:1".parse().unwrap());
        record.compare = vec!["a.json".into(), "b.json".into()];
        record.stochastic = true;
        record.seconds = 2.5;
        round_trip(record.clone());
        record.checkpoint = None;
        round_trip(record);
    }

    #[test]
    fn ipc_clean_argv_round_trips() {
        round_trip(IpcCleanArgs {
            job: Some(name("q-j3a1")),
            wait_s: 10.0,
        });
        round_trip(IpcCleanArgs {
            job: None,
            wait_s: 0.0,
        });
    }

    #[test]
    fn manager_and_worker_argv_round_trip() {
        round_trip(ManagerArgs {
            config: "configs/sweeps/quick.toml".into(),
            out: "runs x".into(),
            listen: Some("tcp/127.0.0.1:7999".into()),
            sweep: true,
            metrics: MetricsArgs {
                metrics_addr: Some("127.0.0.1:9100".parse().unwrap()),
                metrics_targets: Some("runs/prometheus".into()),
            },
        });
        round_trip(ManagerArgs {
            config: "c.toml".into(),
            out: "runs".into(),
            listen: None,
            sweep: false,
            metrics: MetricsArgs::default(),
        });
        round_trip(WorkerArgs {
            run: name("quickstart"),
            connect: "tcp/127.0.0.1:7447".into(),
            credentials: None,
            zenoh_config: Some("tls.json5".into()),
            dir: Some("runs/q/workers/w0".into()),
            id: Some(name("w0")),
            max_jobs: Some(3),
            manager_timeout_s: 12.5,
            progress_s: 0.25,
            metrics: MetricsArgs {
                metrics_addr: Some("127.0.0.1:9101-9199".parse().unwrap()),
                metrics_targets: None,
            },
        });
        round_trip(WorkerArgs {
            run: name("quickstart"),
            connect: "tls/10.0.0.1:7447".into(),
            credentials: Some("creds/worker".into()),
            zenoh_config: None,
            dir: None,
            id: None,
            max_jobs: None,
            manager_timeout_s: 60.0,
            progress_s: 2.0,
            metrics: MetricsArgs::default(),
        });
    }

    #[test]
    fn a_name_that_cannot_be_a_path_is_refused_where_the_argv_is_parsed() {
        let argv = |args: &[&str]| -> Vec<OsString> { args.iter().map(OsString::from).collect() };
        for (bad, why) in [
            ("..", "starts with `.`"),
            ("a/b", "path separator"),
            ("", "is empty"),
        ] {
            let e = parse::<LaunchArgs>(&argv(&["launch", "j.toml", "--job", bad])).unwrap_err();
            assert!(e.to_string().contains(why), "--job {bad:?}: {e}");
            let e = parse::<WorkerArgs>(&argv(&["worker", "--run", bad])).unwrap_err();
            assert!(e.to_string().contains(why), "--run {bad:?}: {e}");
            let e = parse::<SimArgs>(&argv(&["sim", "--job", bad])).unwrap_err();
            assert!(e.to_string().contains(why), "sim --job {bad:?}: {e}");
        }
        let e = parse::<SimArgs>(&argv(&["sim", "--job", "j", "--metrics-addr", "127.0.0.1"]))
            .unwrap_err();
        assert!(e.to_string().contains("has no port"), "{e}");
    }
}
