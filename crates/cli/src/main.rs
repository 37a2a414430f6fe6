//! The `pedigree` binary: subcommands and wiring only; the work lives in
//! the library crates.

mod act;
mod bench;
mod bench_control;
mod bench_curve;
mod bench_learn;
mod bench_pipeline;
mod eval;
mod evo_cmd;
mod graph;
mod record;
mod robot_cmd;
mod rollout;
mod shell;
mod terrain_cmd;
mod train;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};
use pedigree_proto::commands;
use pedigree_proto::{EnvConfig, JointModel, TerrainGenome};

/// `pedigree --version`: the crate's version and the git description of
/// the tree it was built from (as checkpoints record it).
const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (",
    env!("PEDIGREE_GIT_REV"),
    ")"
);

/// pedigree: evolve legged-robot locomotion policies by parental guidance.
#[derive(Parser)]
#[command(version = VERSION, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job: evolve a pedigree with a manager and local workers
    /// (configs/quickstart.toml); writes runs/<name>/ with the store,
    /// blobs, job folders and report/.
    Evolve(evo_cmd::EvolveArgs),
    /// PG-1's experiment: BC→RL transition sweeps and baselines for
    /// families of two parents, spread over a manager and local workers;
    /// writes runs/<name>/report/ (figures, tables, summary.md). Rerunning
    /// resumes with the runs that are missing.
    Sweep(evo_cmd::SweepArgs),
    /// The evolution manager: pedigree, terrain pool, job queue and store;
    /// answers workers over zenoh and never trains.
    Manager(commands::ManagerArgs),
    /// A compute worker: claims jobs from a manager, runs them, reports.
    Worker(commands::WorkerArgs),
    /// A run's species, jobs and leases, read from its store.
    Status(evo_cmd::StatusArgs),
    /// A run's pedigree as DOT, JSON or SVG.
    Tree(evo_cmd::TreeArgs),
    /// Two runs' scores side by side (two sweeps arm by arm, or two
    /// evolutions terrain by terrain and generation by generation), each
    /// row with whether one is shown above the other.
    Compare(evo_cmd::CompareArgs),
    /// (Re)writes a run's report/ from its store and prints the path of
    /// its index.html, the page that ties it together (`--open` opens it).
    Report(evo_cmd::ReportArgs),
    /// Checks that a run folder is whole: the store (SQLite's integrity
    /// and foreign-key checks), the pedigree, one species per finished
    /// job, every blob by its sha256, every checkpoint's weights; exits 1
    /// when anything is damaged.
    Verify(evo_cmd::VerifyArgs),
    /// Robot tools: `robot check` lists a robot and tries whether it stands.
    Robot {
        #[command(subcommand)]
        command: RobotCommand,
    },
    /// Terrain tools.
    Terrain {
        #[command(subcommand)]
        command: TerrainCommand,
    },
    /// Benchmarks that print their figures.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
    /// Print a shell completion script: `source <(pedigree completions
    /// bash)`, or save it where your shell loads completions from.
    Completions {
        /// The shell (bash, zsh, fish, elvish, powershell).
        shell: clap_complete::Shell,
    },
    /// Write a man page per command into a folder (`man -l DIR/pedigree.1`).
    Man {
        /// The folder.
        #[arg(long, default_value = "man")]
        out: PathBuf,
    },
    /// Roll out a random policy on terrains: per-terrain curriculum report,
    /// terrain pictures and a JSON summary.
    Rollout(RolloutArgs),
    /// Train a policy (PPO, optionally distilled from parents) on a job file;
    /// writes runs/<name>/ with checkpoints, metrics.csv and TensorBoard events.
    Train(train::TrainArgs),
    /// Score a checkpoint: d* (the treat distance fetched with probability ½) with its 95% interval, per terrain.
    Eval(commands::EvalArgs),
    /// Run a checkpoint's policy on observations from a JSON file and print
    /// μ, σ and the value as JSON (the reference for ports of the policy).
    Act(act::ActArgs),
    /// Record episodes of a checkpoint (or several side by side) on a
    /// terrain: episode.json and a self-contained index.html player.
    Record(commands::RecordArgs),
    /// Run a job as a process graph (learner, experts, sim actors) and
    /// supervise it; exits with the learner's status.
    Launch(commands::LaunchArgs),
    /// The learner process of a job (spawned by `launch`).
    Learn(commands::LearnArgs),
    /// A sim actor: B envs joining a running job (`launch/attach-sim`).
    Sim(commands::SimArgs),
    /// An expert actor: one parent labelling its terrains (spawned by `launch`).
    Expert(commands::ExpertArgs),
    /// Live table of a job's processes (steps/s, latency, CPU, memory, counters).
    Top(graph::TopArgs),
    /// iceoryx2 resources of jobs on this host.
    Ipc {
        #[command(subcommand)]
        command: graph::IpcCommand,
    },
}

#[derive(Subcommand)]
enum RobotCommand {
    /// Load the robot of an env config, list its joints, limits, masses and
    /// feet, and hold its default pose on flat ground: base height, tilt,
    /// joint errors, contacts, early endings, a verdict and the likely fix.
    /// Exits non-zero when it does not stand.
    Check(robot_cmd::CheckArgs),
}

#[derive(Subcommand)]
enum TerrainCommand {
    /// Write a PNG heightmap (with the treat ring) for each genome.
    Render {
        /// Genomes as kind:difficulty[:seed], e.g. stairs_up:0.5:7.
        #[arg(required = true)]
        genomes: Vec<TerrainGenome>,
        /// Output folder.
        #[arg(long, default_value = "runs/terrains")]
        out: PathBuf,
        /// Radius of the treat ring, m (default: the config's d_init).
        #[arg(long)]
        ring: Option<f32>,
        /// Pixels per heightfield cell.
        #[arg(long, default_value_t = 2)]
        px: usize,
        /// Env config TOML (map size, resolution, curriculum).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Simulator throughput: env steps/s per core, physics steps/s, µs per env step.
    Sim(bench::SimArgs),
    /// Multibody against impulse joints on every terrain: speed and stability.
    Joints(bench::JointsArgs),
    /// Learner update samples/s and inference µs per batch of 64.
    Learn(bench_learn::LearnArgs),
    /// Train a job for a few minutes per seed: time to 3 m and 5 m, σ, lr, KL, and d* at the end.
    LearnCurve(bench_curve::LearnCurveArgs),
    /// The process graph against the in-process loop: env steps/s, their
    /// ratio, batch round trip, and 1 → 2 sim actors scaling.
    Pipeline(bench_pipeline::PipelineArgs),
    /// The manager under N simulated workers on loopback (32 to 256 by
    /// default): claims/s, claim, upload and report latency p50/p99, its
    /// CPU, RSS and store size, with and without a kill halfway; fails if a
    /// job was lost or counted twice.
    ControlPlane(bench_control::ControlPlaneArgs),
    /// The manager process of one control-plane benchmark run.
    #[command(hide = true)]
    ControlPlaneManager(bench_control::LoadManagerArgs),
    /// The answering side of the pipeline benchmark's bare ping-pong.
    #[command(hide = true)]
    Pong {
        /// Service namespace.
        #[arg(long)]
        tag: String,
        /// Payload bytes.
        #[arg(long)]
        bytes: usize,
        /// Work before each answer, µs.
        #[arg(long, default_value_t = 0)]
        busy_us: u64,
    },
}

/// Arguments of `pedigree rollout`.
#[derive(clap::Args)]
pub struct RolloutArgs {
    /// Env config TOML (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Terrains (override the config's), as kind:difficulty[:seed].
    #[arg(long, num_args = 1..)]
    terrain: Vec<TerrainGenome>,
    /// Envs (overrides the config's).
    #[arg(long)]
    envs: Option<usize>,
    /// Simulated seconds per env.
    #[arg(long, default_value_t = 20.0)]
    seconds: f32,
    /// Output folder.
    #[arg(long, default_value = "runs/rollout")]
    out: PathBuf,
}

/// Loads the env config from `path`, or the embedded default. A job file
/// (`pedigree train`'s, with an `[env]` table and a `name`) gives its
/// `[env]`, so a trained job is scored, checked or recorded in the env it
/// trained in: `pedigree eval CKPT --env configs/jobs/a1-flat.toml`.
pub fn load_config(path: Option<&PathBuf>) -> Result<EnvConfig> {
    let Some(p) = path else {
        return Ok(EnvConfig::default());
    };
    let is_job = std::fs::read_to_string(p)
        .ok()
        .and_then(|text| text.parse::<toml::Table>().ok())
        .is_some_and(|t| t.get("env").is_some_and(toml::Value::is_table) && t.contains_key("name"));
    Ok(if is_job {
        pedigree_proto::TrainConfig::from_file(p)?.env
    } else {
        EnvConfig::from_file(p)?
    })
}

/// Parses a joint model name for clap.
pub fn parse_joint_model(s: &str) -> Result<JointModel, String> {
    match s {
        "impulse" => Ok(JointModel::Impulse),
        "multibody" => Ok(JointModel::Multibody),
        _ => Err(format!(
            "unknown joint model `{s}`; expected impulse or multibody"
        )),
    }
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Robot {
            command: RobotCommand::Check(args),
        } => robot_cmd::check(&args),
        Command::Terrain {
            command:
                TerrainCommand::Render {
                    genomes,
                    out,
                    ring,
                    px,
                    config,
                },
        } => terrain_cmd::render(&genomes, &out, ring, px, config.as_ref()),
        Command::Bench { command } => match command {
            BenchCommand::Sim(args) => bench::sim(&args),
            BenchCommand::Joints(args) => bench::joints(&args),
            BenchCommand::Learn(args) => bench_learn::learn(&args),
            BenchCommand::LearnCurve(args) => bench_curve::learn_curve(&args),
            BenchCommand::Pipeline(args) => bench_pipeline::pipeline(&args),
            BenchCommand::ControlPlane(args) => bench_control::control_plane(&args),
            BenchCommand::ControlPlaneManager(args) => bench_control::serve_manager(&args),
            BenchCommand::Pong {
                tag,
                bytes,
                busy_us,
            } => pedigree_actors::pingpong::serve(
                &tag,
                bytes,
                std::time::Duration::from_micros(busy_us),
                std::time::Duration::from_secs(5),
            ),
        },
        Command::Evolve(args) => {
            let code = evo_cmd::evolve(&args)?;
            std::process::exit(code);
        }
        Command::Sweep(args) => {
            let code = evo_cmd::sweep(&args)?;
            std::process::exit(code);
        }
        Command::Manager(args) => evo_cmd::manager(&args),
        Command::Worker(args) => evo_cmd::worker(&args),
        Command::Status(args) => evo_cmd::status(&args),
        Command::Tree(args) => evo_cmd::tree(&args),
        Command::Compare(args) => evo_cmd::compare(&args),
        Command::Verify(args) => evo_cmd::verify(&args),
        Command::Report(args) => evo_cmd::report_cmd(&args),
        Command::Completions { shell } => shell::completions(shell),
        Command::Man { out } => shell::man(&out),
        Command::Rollout(args) => rollout::run(&args),
        Command::Act(args) => act::act(&args),
        Command::Train(args) => train::train(&args),
        Command::Eval(args) => eval::eval(&args),
        Command::Record(args) => record::run(&args),
        Command::Launch(args) => {
            let code = graph::launch(&args)?;
            std::process::exit(code);
        }
        Command::Learn(args) => graph::learn(&args),
        Command::Sim(args) => graph::sim(&args),
        Command::Expert(args) => graph::expert(&args),
        Command::Top(args) => graph::top(&args),
        Command::Ipc { command } => graph::ipc_cmd(&command),
    }
}
