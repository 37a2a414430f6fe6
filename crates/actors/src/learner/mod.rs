//! `pedigree learn`: the learner process. [`IpcEnv`] presents the attached
//! sim actors as one [`VecEnvironment`] (one segment per actor), so the
//! learning core's runner and session train on them unchanged: actions are
//! served per actor batch as it arrives, the experts' labels are joined
//! with the rollout at the end of the iteration, and actors join and leave
//! at iteration boundaries.
//!
//! | module | holds |
//! | --- | --- |
//! | this one | [`LearnerOptions`] and [`run`]: the job's config, parents and session |
//! | `env` | [`IpcEnv`]: the env interface the runner drives, and the label wait |
//! | `ports` | the iceoryx2 messages: batches in, actions and restarts out, labels in |
//! | `roster` | the attached actors: admit, refuse, restart, drop, curricula carried over |
//! | `labels` | the label join: which labels a rollout needs, which arrived, copied into it |
//! | `figures` | the learner's own metrics and the curricula's medians |

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};
use pedigree_learn::checkpoint;
use pedigree_learn::session::{Session, SessionPlan};
use pedigree_learn::EnvSpec;
use pedigree_learn::RunFolder;
use pedigree_proto::{Name, TrainConfig};
use tch::Device;

mod env;
mod figures;
mod labels;
mod ports;
mod roster;

pub use env::IpcEnv;
use figures::{spawn_metrics, Figures};

/// What the learner needs to know of the job.
#[derive(Debug, Clone)]
pub struct LearnerOptions {
    /// Job (service namespace).
    pub job: Name,
    /// The job file.
    pub config: PathBuf,
    /// The job folder: config.toml, metrics.csv, tb/, checkpoints/, metrics/.
    pub dir: PathBuf,
    /// Sim actors to wait for before the first iteration.
    pub expect_sims: usize,
    /// `--resume` as for `pedigree train`.
    pub resume: Option<String>,
    /// Student device.
    pub device: Device,
    /// Code revision (provenance).
    pub code_revision: String,
    /// Override of `budget.iterations`.
    pub iterations: Option<u64>,
    /// Override of `budget.max_minutes`.
    pub max_minutes: Option<f64>,
}

/// Runs the learner of a job until its budget is spent or it is signalled;
/// then tells the sim actors to stop.
pub fn run(opts: &LearnerOptions, stop: Arc<AtomicBool>) -> Result<()> {
    let mut cfg = TrainConfig::from_file(&opts.config)?;
    if let Some(i) = opts.iterations {
        cfg.budget.iterations = i;
    }
    if let Some(m) = opts.max_minutes {
        cfg.budget.max_minutes = Some(m);
    }
    cfg.validate()
        .map_err(|e| e.in_file(&opts.config))
        .context("after command-line overrides")?;
    tch::set_num_threads(cfg.torch_threads as i32);
    std::fs::create_dir_all(&opts.dir).with_context(|| opts.dir.display().to_string())?;
    let plan = SessionPlan::new(
        opts.dir.clone(),
        opts.resume.as_deref(),
        opts.device,
        &opts.code_revision,
        &opts.config,
    )?;
    let figures = Arc::new(Mutex::new(Figures::default()));
    let metrics_stop = Arc::new(AtomicBool::new(false));
    spawn_metrics(
        opts.job.to_string(),
        RunFolder::new(&opts.dir).process_metrics(),
        figures.clone(),
        metrics_stop.clone(),
    );
    let layout = pedigree_sim::VecEnv::layout_of(&cfg.env)?;
    let spec = EnvSpec::of_layout(&layout);
    // Parents are checked before anything waits on the graph, so a missing
    // or mismatched one fails at once.
    let mut parents = Vec::new();
    for (i, e) in cfg.experts.iter().enumerate() {
        let path = e.manifest(i, &opts.config)?;
        let loaded = checkpoint::load(path, &spec, Device::Cpu)
            .with_context(|| format!("{}: experts[{i}]", opts.config.display()))?;
        parents.push(loaded.manifest.weights.sha256.clone());
    }
    let env = IpcEnv::new(
        &opts.job,
        &cfg,
        layout,
        &opts.config,
        &opts.dir,
        opts.expect_sims,
        figures.clone(),
    )?;
    let mut session = Session::open(&cfg, env, Vec::new(), parents, plan)?;
    let result = session.run(&stop, |rep| {
        if let Ok(mut f) = figures.lock() {
            let u = &rep.update;
            let c = &mut f.counters;
            c.iteration = rep.iteration as f64;
            c.bc_weight = u.bc_weight;
            c.lr = u.learning_rate;
            c.loss_surrogate = u.surrogate;
            c.loss_bc_mu = u.bc_mu;
            c.loss_value = u.value;
        }
    });
    metrics_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    result?;
    Ok(())
}
