//! One training session over any [`VecEnvironment`]: the run folder, a new
//! student or one resumed from a checkpoint, the budget, the progress bar,
//! the log, the checkpoint cadence and a clean stop on SIGINT/SIGTERM.
//! `pedigree train` (local envs) and `pedigree learn` (envs in sim-actor
//! processes) both run it, so there is one training loop.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use pedigree_proto::TrainConfig;
use tch::Device;

use crate::checkpoint;
use crate::error::LearnError;
use crate::folder::RunFolder;
use crate::folder_lock::FolderLock;
use crate::label::Expert;
use crate::log::RunLog;
use crate::policy::ActorCritic;
use crate::ppo::Ppo;
use crate::runner::{Curricula, IterationReport, Runner, RunnerConfig, VecEnvironment};

/// Where a session writes and what it starts from.
pub struct SessionPlan {
    /// The run folder: config.toml, metrics.csv, tb/, checkpoints/.
    pub run_dir: PathBuf,
    /// The manifest to resume from (`None`: a new student).
    pub resume_from: Option<PathBuf>,
    /// Torch device of the student.
    pub device: Device,
    /// Code revision (provenance).
    pub code_revision: String,
    /// The job file, for messages.
    pub config_path: PathBuf,
}

impl SessionPlan {
    /// The plan for `run_dir` and a `--resume` argument (`None`, `"latest"`
    /// or a manifest path). A run folder that already holds checkpoints is
    /// refused without `--resume`, so nothing is overwritten, and so is one
    /// that a live session writes (its pid is named).
    pub fn new(
        run_dir: PathBuf,
        resume: Option<&str>,
        device: Device,
        code_revision: &str,
        config_path: &Path,
    ) -> Result<SessionPlan, LearnError> {
        // A live session of the run is named now, before any env is built;
        // the lock itself is taken when this session starts writing.
        if run_dir.is_dir() {
            drop(FolderLock::acquire(&run_dir, "learner", Duration::ZERO)?);
        }
        let folder = RunFolder::new(&run_dir);
        let resume_from = match resume {
            None => {
                if folder.latest_checkpoint().exists() {
                    return Err(LearnError::RunExists {
                        dir: run_dir.to_path_buf(),
                    });
                }
                None
            }
            Some("latest") => Some(folder.latest_checkpoint()),
            Some(p) => Some(PathBuf::from(p)),
        };
        Ok(SessionPlan {
            run_dir,
            resume_from,
            device,
            code_revision: code_revision.to_string(),
            config_path: config_path.to_path_buf(),
        })
    }
}

/// A runner ready to train, and the seconds already trained (resume).
pub struct Session<E: VecEnvironment + Curricula> {
    /// The runner.
    pub runner: Runner<E>,
    elapsed0: f64,
    plan: SessionPlan,
    cfg: TrainConfig,
}

/// How a session ended.
pub struct SessionEnd {
    /// The last checkpoint written.
    pub checkpoint: PathBuf,
    /// Whether a signal stopped it before its budget.
    pub interrupted: bool,
}

/// A flag raised by SIGINT or SIGTERM, so training stops at the end of the
/// iteration with a checkpoint; a second signal terminates at once.
pub fn stop_flag() -> Result<Arc<AtomicBool>, LearnError> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        // Registered first, so it sees the flag as it was before this signal.
        signal_hook::flag::register_conditional_shutdown(sig, 130, flag.clone())
            .map_err(LearnError::Signal)?;
        signal_hook::flag::register(sig, flag.clone()).map_err(LearnError::Signal)?;
    }
    Ok(flag)
}

fn style() -> ProgressStyle {
    ProgressStyle::with_template("{spinner} it {pos}/{len} [{bar:30}] {msg} ETA {eta}")
        .expect("valid template")
        .progress_chars("=> ")
}

impl<E: VecEnvironment + Curricula> Session<E> {
    /// Builds the runner: a fresh student seeded by the job, or the
    /// checkpoint's weights, optimiser, RNG and env state.
    pub fn open(
        cfg: &TrainConfig,
        env: E,
        experts: Vec<Expert>,
        external_parents: Vec<String>,
        plan: SessionPlan,
    ) -> Result<Session<E>, LearnError> {
        let spec = env.spec();
        let dev = plan.device;
        let runner_cfg = RunnerConfig {
            run: cfg.name.clone(),
            schedule: cfg.schedule,
            seed: cfg.seed,
            code_revision: plan.code_revision.clone(),
            external_parents,
        };
        let (runner, elapsed0) = match &plan.resume_from {
            None => {
                tch::manual_seed(cfg.seed as i64);
                let policy = match &cfg.init_from {
                    None => ActorCritic::new(&cfg.policy, spec.obs_dim, spec.action_dim, dev),
                    Some(from) => {
                        let path = from
                            .local("init_from")
                            .map_err(|e| e.in_file(&plan.config_path))?;
                        let start_from = |message: String| LearnError::StartFrom {
                            from: format!("init_from {}", path.display()),
                            message,
                        };
                        let loaded = checkpoint::load(path, &spec, dev)
                            .map_err(|e| start_from(e.to_string()))?;
                        if loaded.manifest.policy != cfg.policy {
                            return Err(start_from(format!(
                                "the checkpoint's [policy] differs from {}'s",
                                plan.config_path.display()
                            )));
                        }
                        eprintln!(
                            "{}: starting from the weights of {} (iteration {})",
                            cfg.name,
                            path.display(),
                            loaded.manifest.provenance.iteration
                        );
                        loaded.policy
                    }
                };
                let learner = Ppo::new(policy, cfg.ppo.clone());
                (Runner::new(env, learner, experts, runner_cfg)?, 0.0)
            }
            Some(path) => {
                let start_from = |message: String| LearnError::StartFrom {
                    from: format!("--resume {}", path.display()),
                    message,
                };
                let loaded =
                    checkpoint::load(path, &spec, dev).map_err(|e| start_from(e.to_string()))?;
                if loaded.manifest.policy != cfg.policy {
                    return Err(start_from(format!(
                        "the checkpoint's [policy] differs from {}'s",
                        plan.config_path.display()
                    )));
                }
                let prov = loaded.manifest.provenance.clone();
                let mut learner = Ppo::new(loaded.policy, cfg.ppo.clone());
                let train =
                    checkpoint::restore_training(&loaded.manifest, &loaded.path, &mut learner)?;
                if train.ppo != cfg.ppo {
                    eprintln!(
                        "warning: [ppo] in {} differs from the checkpoint's; the resumed run uses the file's and will not retrace the original curve",
                        plan.config_path.display()
                    );
                }
                let mut runner = Runner::new(env, learner, experts, runner_cfg)?;
                let dir = loaded.path.parent().unwrap_or(Path::new("."));
                runner.resume(&train, dir, prov.iteration, prov.env_steps)?;
                eprintln!(
                    "resuming {} at iteration {} ({} env steps)",
                    cfg.name, prov.iteration, prov.env_steps
                );
                (runner, train.elapsed_s)
            }
        };
        Ok(Session {
            runner,
            elapsed0,
            plan,
            cfg: cfg.clone(),
        })
    }

    /// Trains until the budget is spent or `stop` is raised, logging every
    /// iteration (and handing its report to `on_iteration`) and writing a
    /// checkpoint every `checkpoint_every` iterations and at the end.
    pub fn run(
        &mut self,
        stop: &AtomicBool,
        mut on_iteration: impl FnMut(&IterationReport),
    ) -> Result<SessionEnd, LearnError> {
        let cfg = &self.cfg;
        let run_dir = &self.plan.run_dir;
        let folder = RunFolder::new(run_dir);
        let ckpt_dir = folder.checkpoints();
        let runner = &mut self.runner;
        std::fs::create_dir_all(run_dir).map_err(|e| LearnError::io(run_dir, e))?;
        // Before the first write: two live sessions of one run would
        // interleave its log and overwrite each other's checkpoints.
        let _lock = FolderLock::acquire(run_dir, "learner", Duration::ZERO)?;
        // Paths as the run used them, but absolute: the copy is read from
        // anywhere (`pedigree eval --env runs/<job>/config.toml`).
        let text = toml::to_string_pretty(&cfg.with_absolute_paths())?;
        checkpoint::write_atomic(&folder.config(), text.as_bytes())?;
        let resumed_at = self.plan.resume_from.as_ref().map(|_| runner.iteration());
        let mut log = RunLog::open(run_dir, resumed_at)?;
        let total = cfg.budget.iterations;
        let bar = ProgressBar::new(total).with_style(style());
        bar.set_position(runner.iteration());
        let on_terminal = !bar.is_hidden();
        let started = Instant::now();
        let elapsed = |elapsed0: f64| elapsed0 + started.elapsed().as_secs_f64();
        let mut last_ckpt = None;
        let mut interrupted = false;
        eprintln!(
            "training {}: {} envs × {} steps per iteration, {} parameters, {} → {}",
            cfg.name,
            runner.env.num_envs(),
            cfg.ppo.steps_per_env,
            runner.learner.policy.num_parameters(),
            self.plan.config_path.display(),
            run_dir.display()
        );
        while runner.iteration() < total {
            if stop.load(Ordering::Relaxed) {
                eprintln!("interrupted: writing a checkpoint (a second signal stops at once)");
                interrupted = true;
                break;
            }
            let t = elapsed(self.elapsed0);
            if cfg.budget.max_minutes.is_some_and(|m| t >= m * 60.0) {
                eprintln!("time budget reached after {:.1} min", t / 60.0);
                break;
            }
            if cfg
                .budget
                .env_steps
                .is_some_and(|s| runner.env_steps() >= s)
            {
                eprintln!("env-step budget reached");
                break;
            }
            let rep = runner.iterate()?;
            log.log(rep.iteration, &rep.scalars())?;
            on_iteration(&rep);
            let msg = format!(
                "{:.0} steps/s  reward {:+.3}  score {:.2} m  w {:.3}",
                rep.steps_per_s(),
                rep.mean_reward,
                rep.score,
                rep.update.bc_weight
            );
            bar.set_position(rep.iteration);
            bar.set_message(msg.clone());
            if !on_terminal && (rep.iteration.is_multiple_of(10) || rep.iteration == 1) {
                eprintln!(
                    "it {}/{total}  {:.1} min  {msg}",
                    rep.iteration,
                    elapsed(self.elapsed0) / 60.0
                );
            }
            if rep.iteration.is_multiple_of(cfg.checkpoint_every) {
                last_ckpt = Some(runner.checkpoint(&ckpt_dir, elapsed(self.elapsed0))?);
            }
        }
        bar.finish_and_clear();
        if last_ckpt
            .as_ref()
            .is_none_or(|_| !runner.iteration().is_multiple_of(cfg.checkpoint_every))
        {
            last_ckpt = Some(runner.checkpoint(&ckpt_dir, elapsed(self.elapsed0))?);
        }
        let checkpoint = last_ckpt.expect("written above");
        println!(
            "{}: {} iterations, {} env steps in {:.1} min; checkpoint {}",
            cfg.name,
            runner.iteration(),
            runner.env_steps(),
            elapsed(self.elapsed0) / 60.0,
            checkpoint.display()
        );
        if let Some((bytes, s)) = runner.last_episodes_saved() {
            println!(
                "  episodes in progress kept in the checkpoint: {:.1} MB, written in {:.2} s",
                bytes as f64 / 1e6,
                s
            );
        }
        for (k, v) in runner.env.metrics() {
            println!("  {k} = {v:.3}");
        }
        println!(
            "  log: {} and {}",
            log.csv_path().display(),
            log.tb_path().display()
        );
        Ok(SessionEnd {
            checkpoint,
            interrupted,
        })
    }
}
