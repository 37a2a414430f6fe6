//! The evolution config (`configs/quickstart.toml`, `configs/paper.toml`):
//! the initial terrain pool, the coevolution thresholds, the limits of the
//! run, the evaluation budget, job leases, the control plane's endpoints and
//! the training-job template every specialist and child starts from.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use pedigree_proto::error::FieldError;
use pedigree_proto::{
    BlendSchedule, BudgetConfig, ConfigError, MutationDirection, TerrainGenome, TrainConfig,
};
use serde::{Deserialize, Serialize};

/// The terrain pool and POET-style coevolution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoolConfig {
    /// The gen-0 terrains; each gets a specialist.
    pub terrains: Vec<TerrainGenome>,
    /// Active terrains at most; the oldest admitted one is archived beyond.
    pub max_active: usize,
    /// A species whose score on a terrain reaches this (metres) has
    /// mastered it: mutants of that terrain are proposed.
    pub master_threshold: f64,
    /// Mutants proposed per mastered terrain.
    pub candidates: usize,
    /// `TerrainGenome::mutate` step (difficulty moves by at most this).
    pub mutation_step: f32,
    /// Which way mutants' difficulty moves: `either` (POET's symmetric
    /// step; the default) or `harder` (only up, and flat becomes another
    /// kind), so the pool's frontier moves outward. Not written when
    /// `either`, so a run stored before it existed resumes unchanged.
    #[serde(skip_serializing_if = "is_either")]
    pub mutation_direction: MutationDirection,
    /// Minimal criterion: a candidate is admitted only if some current
    /// species scores within [mc_low, mc_high] on it.
    pub mc_low: f64,
    /// Upper end of the minimal criterion.
    pub mc_high: f64,
    /// Nearest neighbours (active and archived terrains) averaged for novelty.
    pub novelty_k: usize,
}

fn is_either(d: &MutationDirection) -> bool {
    *d == MutationDirection::Either
}

impl Default for PoolConfig {
    fn default() -> Self {
        PoolConfig {
            terrains: Vec::new(),
            max_active: 8,
            master_threshold: 3.0,
            candidates: 4,
            mutation_step: 0.2,
            mutation_direction: MutationDirection::Either,
            mc_low: 1.0,
            mc_high: 6.0,
            novelty_k: 3,
        }
    }
}

/// When the run ends: when no job is left to give under these limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// No child beyond this generation.
    pub max_generations: u32,
    /// Species in all (specialists and children).
    pub max_species: usize,
    /// Terrains admitted by mutation.
    pub max_mutations: usize,
    /// Terrains admitted by mutation while the pedigree's deepest
    /// generation is the same (unset: no limit). Mutation rounds come
    /// before breeding, so without it specialists that master their
    /// terrains spend every mutation in generation 0; with 1, the pool
    /// grows by at most one terrain a generation and keeps growing as
    /// children master it. Not written when unset, so a run stored before
    /// it existed resumes unchanged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_mutations_per_generation: Option<usize>,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        LimitsConfig {
            max_generations: 3,
            max_species: 12,
            max_mutations: 4,
            max_mutations_per_generation: None,
        }
    }
}

/// Choices of the default selection policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyChoices {
    /// Train a specialist on every terrain admitted by mutation (otherwise
    /// the best current species holds its niche, POET's transfer).
    pub specialists_on_new_terrains: bool,
}

impl Default for PolicyChoices {
    fn default() -> Self {
        PolicyChoices {
            specialists_on_new_terrains: true,
        }
    }
}

/// The evaluation budget: every species on every active terrain, scored by
/// d\* on the ladder (`pedigree eval`'s default protocol).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluationConfig {
    /// Ladder rungs, evenly spaced from the curriculum's d_min to `max_distance`.
    pub rungs: usize,
    /// Envs (one episode each, of `env.task.episode_s`) per rung.
    pub envs_per_rung: usize,
    /// The longest treat distance scored, m: past the training curriculum's
    /// d_max so that the best species is not scored at a cap.
    pub max_distance: f32,
    /// Seed of the evaluation envs (the same for every species: a fair race).
    pub seed: u64,
    /// Score sampled actions only, instead of the policy mean (the
    /// headline) and sampled actions.
    pub stochastic: bool,
    /// Checkpoints scored along each training run too (the sweep's
    /// efficiency claim); off unless set. Not written when off, so a run
    /// stored before it existed resumes unchanged.
    #[serde(skip_serializing_if = "AlongConfig::is_off")]
    pub along: AlongConfig,
}

impl Default for EvaluationConfig {
    fn default() -> Self {
        EvaluationConfig {
            rungs: 16,
            envs_per_rung: 8,
            max_distance: 40.0,
            seed: 1000,
            stochastic: false,
            along: AlongConfig::default(),
        }
    }
}

/// Intermediate checkpoints of a training run scored on its own training
/// terrains, with the headline's actions on a smaller ladder (the final
/// checkpoint keeps the full one): how soon a run reaches a level, which a
/// final score alone cannot tell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlongConfig {
    /// Checkpoints scored, evenly spaced over the run (0 = none). Only
    /// checkpoints the learner wrote (every `job.checkpoint_every`
    /// iterations) can be scored: the nearest one to each even share is.
    pub checkpoints: usize,
    /// Ladder rungs, from d_min to `evaluation.max_distance`.
    pub rungs: usize,
    /// Envs (one episode each) per rung.
    pub envs_per_rung: usize,
}

impl Default for AlongConfig {
    fn default() -> Self {
        AlongConfig {
            checkpoints: 0,
            rungs: 8,
            envs_per_rung: 4,
        }
    }
}

impl AlongConfig {
    /// True when no checkpoint along the way is scored.
    pub fn is_off(&self) -> bool {
        self.checkpoints == 0
    }
}

/// Job leases.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JobsConfig {
    /// A job that failed this many times is marked failed.
    pub max_attempts: u32,
    /// A lease without progress for this long expires (seconds).
    pub lease_s: f64,
    /// Workers report progress this often (seconds).
    pub progress_s: f64,
    /// Sim actors per training terrain.
    pub sims_per_terrain: usize,
    /// Envs per sim actor.
    pub envs_per_sim: usize,
    /// Where training jobs' learners run: `cpu` (the default), `cuda` (only
    /// workers with a CUDA device get training jobs) or `auto` (CUDA where
    /// the worker has it, else the CPU).
    #[serde(skip_serializing_if = "LearnerDevice::is_cpu")]
    pub learner_device: LearnerDevice,
}

/// Where a training job's learner runs (`jobs.learner_device`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LearnerDevice {
    /// The CPU, on any worker.
    #[default]
    Cpu,
    /// A CUDA device: only a worker that has one gets the job.
    Cuda,
    /// A CUDA device where the worker has one, else the CPU.
    Auto,
}

impl LearnerDevice {
    /// True for the default (`cpu`).
    pub fn is_cpu(&self) -> bool {
        *self == LearnerDevice::Cpu
    }

    /// The learner's `--device` on a worker with `cuda_devices` devices,
    /// or `None` when this worker cannot run it.
    pub fn on(self, cuda_devices: u32) -> Option<&'static str> {
        match (self, cuda_devices > 0) {
            (LearnerDevice::Cpu, _) | (LearnerDevice::Auto, false) => Some("cpu"),
            (LearnerDevice::Cuda | LearnerDevice::Auto, true) => Some("cuda"),
            (LearnerDevice::Cuda, false) => None,
        }
    }
}

impl Default for JobsConfig {
    fn default() -> Self {
        JobsConfig {
            max_attempts: 3,
            lease_s: 120.0,
            progress_s: 2.0,
            sims_per_terrain: 1,
            envs_per_sim: 32,
            learner_device: LearnerDevice::Cpu,
        }
    }
}

/// Where the manager listens and the workers connect, and who may.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// The manager's zenoh endpoint; loopback by default. `tls/…` under
    /// the run's credentials, `tcp/…` with `auth = "none"`.
    pub listen: String,
    /// Who may talk to the manager (ignored when `zenoh_config` is given:
    /// that file's TLS and access control are used as they are).
    pub auth: ControlAuth,
    /// A zenoh config file (JSON5) for TLS and access control of your own
    /// (`launch/make-certs`); its endpoints are overridden by
    /// `listen`/`--connect`.
    pub zenoh_config: Option<PathBuf>,
    /// On a `tls/` endpoint, the manager owns the port and passes zenoh
    /// (on loopback) only connections that open with a TLS ClientHello,
    /// turning strangers away with their address logged (docs/cluster.md).
    /// Off: zenoh listens on the endpoint itself.
    pub front_door: bool,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            listen: "tls/127.0.0.1:7447".into(),
            auth: ControlAuth::Run,
            zenoh_config: None,
            front_door: true,
        }
    }
}

/// How the control plane keeps out peers that are not the run's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControlAuth {
    /// Mutual TLS with credentials made for the run in
    /// `<run>/credentials/` (mode 0600), and access control by role.
    Run,
    /// None: anyone who reaches the endpoint can read the run's progress
    /// and policies and claim, report or upload as a worker.
    None,
}

impl ControlConfig {
    /// Checks that `listen` (the config's or an override) suits `auth`.
    pub fn check_listen(&self, listen: &str) -> Result<(), FieldError> {
        if self.zenoh_config.is_some() {
            return Ok(());
        }
        let address = listen.split_once('/').map_or(listen, |(_, a)| a);
        match self.auth {
            ControlAuth::Run if !listen.starts_with("tls/") => Err(bad(
                "control.listen",
                format!("{listen} is not authenticated; with control.auth = \"run\" (the default) the manager listens over mutual TLS with the run's own credentials: write tls/{address}, or set control.auth = \"none\" to let anyone who reaches it in"),
            )),
            ControlAuth::None if !listen.starts_with("tcp/") => Err(bad(
                "control.listen",
                format!("{listen} needs certificates; with control.auth = \"none\" write tcp/{address}"),
            )),
            _ => Ok(()),
        }
    }
}

/// Where the workers run: started here by `pedigree evolve`/`sweep`
/// (`local`), or submitted to a Slurm cluster as an `sbatch` array of
/// `pedigree worker`s (`slurm`). Not part of a run's identity: a run may
/// resume on another engine. The command line's `--slurm`, `--partition`,
/// … override it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClusterConfig {
    /// `local` or `slurm`.
    pub engine: ClusterEngine,
    /// Slurm partition (`sbatch --partition`); the cluster's default when unset.
    pub partition: Option<String>,
    /// CPUs per worker (`--cpus-per-task`): a worker runs a learner and
    /// its sim actors.
    pub worker_cpus: u32,
    /// GPUs per worker (`--gres=gpu:G`); 0 asks for none.
    pub worker_gpus: u32,
    /// Time limit per worker (`--time`, Slurm's format, e.g. `04:00:00`);
    /// a worker that reaches it loses its lease, and the job is re-queued.
    pub time: Option<String>,
    /// The endpoint the workers dial; default: the manager's `listen`,
    /// with an unspecified address (`0.0.0.0`, `[::]`) replaced by this
    /// host's name.
    pub connect: Option<String>,
    /// More `sbatch` options, passed as they are (e.g. `--account=lab`).
    pub sbatch_args: Vec<String>,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        ClusterConfig {
            engine: ClusterEngine::Local,
            partition: None,
            worker_cpus: 2,
            worker_gpus: 0,
            time: None,
            connect: None,
            sbatch_args: Vec::new(),
        }
    }
}

/// Which engine places the workers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClusterEngine {
    /// Child processes of `pedigree evolve`/`sweep` on this host.
    Local,
    /// An `sbatch` array job, one `pedigree worker` per task.
    Slurm,
}

impl ClusterConfig {
    /// True when nothing is set (such a section is not written into the
    /// stored config, so runs stored before it existed still resume).
    pub fn is_default(&self) -> bool {
        *self == ClusterConfig::default()
    }

    /// Checks the values `sbatch` would otherwise refuse later.
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.worker_cpus == 0 || self.worker_cpus > 4096 {
            return Err(bad(
                "cluster.worker_cpus",
                format!("{} is not in 1..=4096", self.worker_cpus),
            ));
        }
        if self.worker_gpus > 64 {
            return Err(bad(
                "cluster.worker_gpus",
                format!("{} is not in 0..=64", self.worker_gpus),
            ));
        }
        let plain = |s: &str| {
            !s.is_empty()
                && s.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b"-_:.,".contains(&b))
        };
        if let Some(p) = &self.partition {
            if !plain(p) {
                return Err(bad(
                    "cluster.partition",
                    format!("`{p}` is not a partition name"),
                ));
            }
        }
        if let Some(t) = &self.time {
            if !plain(t) {
                return Err(bad(
                    "cluster.time",
                    format!("`{t}` is not a Slurm time (e.g. 04:00:00 or 2-00:00:00)"),
                ));
            }
        }
        for (i, a) in self.sbatch_args.iter().enumerate() {
            if !a.starts_with('-') {
                return Err(bad(
                    format!("cluster.sbatch_args[{i}]"),
                    format!(
                        "`{a}` is not an option (write `--account=lab`, one string per option)"
                    ),
                ));
            }
            for own in [
                "--array",
                "--output",
                "--error",
                "--job-name",
                "--parsable",
                "--chdir",
            ] {
                if a == own || a.starts_with(&format!("{own}=")) {
                    return Err(bad(
                        format!("cluster.sbatch_args[{i}]"),
                        format!("`{a}` is set by pedigree itself"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// What differs between specialists and children.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainKindConfig {
    /// The BC/RL blend.
    pub schedule: BlendSchedule,
    /// The job's budget.
    pub budget: BudgetConfig,
}

/// A whole evolution run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvolveConfig {
    /// Run name: `runs/<name>/`.
    pub name: String,
    /// Seed of the manager's choices (mutations) and of the jobs' seeds.
    #[serde(default)]
    pub seed: u64,
    /// Local workers `pedigree evolve` starts.
    #[serde(default = "default_workers")]
    pub workers: usize,
    /// The terrain pool.
    #[serde(default)]
    pub pool: PoolConfig,
    /// Run limits.
    #[serde(default)]
    pub limits: LimitsConfig,
    /// Selection policy choices.
    #[serde(default)]
    pub policy: PolicyChoices,
    /// Evaluation budget.
    #[serde(default)]
    pub evaluation: EvaluationConfig,
    /// Leases and job shape.
    #[serde(default)]
    pub jobs: JobsConfig,
    /// Control plane.
    #[serde(default)]
    pub control: ControlConfig,
    /// Where the workers run.
    #[serde(default, skip_serializing_if = "ClusterConfig::is_default")]
    pub cluster: ClusterConfig,
    /// Gen-0 specialists.
    pub specialist: TrainKindConfig,
    /// Children of later generations.
    pub child: TrainKindConfig,
    /// The training-job template (a job file's fields; name, terrains,
    /// experts, schedule, budget and graph are set per job).
    #[serde(default)]
    pub job: TrainConfig,
}

fn default_workers() -> usize {
    2
}

/// A relative `path` taken from the folder of the config file `origin`.
pub(crate) fn beside(origin: &Path, path: &mut PathBuf) {
    if path.is_relative() {
        *path = origin.parent().unwrap_or(Path::new(".")).join(&*path);
    }
}

/// The paths every run config holds (zenoh config, URDF), taken from the
/// folder of `origin`.
pub(crate) fn resolve_run_paths(origin: &Path, control: &mut ControlConfig, job: &mut TrainConfig) {
    if let Some(z) = &mut control.zenoh_config {
        beside(origin, z);
    }
    if let Some(urdf) = &mut job.env.robot.urdf {
        beside(origin, urdf);
    }
}

/// Parses TOML and checks it; errors name `origin` and, for a value that
/// parsed but cannot be used, the field (proto's [`ConfigError`]).
pub(crate) fn parse_checked<T: serde::de::DeserializeOwned>(
    text: &str,
    origin: &Path,
    check: impl FnOnce(&T) -> Result<(), FieldError>,
) -> Result<T> {
    let cfg: T = toml::from_str(text).map_err(|e| ConfigError::Parse {
        file: origin.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
    check(&cfg).map_err(|e| e.in_file(origin))?;
    Ok(cfg)
}

/// A config check's refusal of `field`.
pub(crate) fn bad(field: impl Into<String>, message: impl Into<String>) -> FieldError {
    FieldError {
        field: field.into(),
        message: message.into(),
    }
}

impl EvolveConfig {
    /// Reads and validates a config file; errors name the file and field.
    pub fn from_file(path: &Path) -> Result<EvolveConfig> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let mut cfg = Self::from_toml_str(&text, path)?;
        resolve_run_paths(path, &mut cfg.control, &mut cfg.job);
        Ok(cfg)
    }

    /// Parses and validates TOML; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<EvolveConfig> {
        parse_checked(text, origin, EvolveConfig::validate)
    }

    /// Checks ranges and cross-field rules; the error names the field.
    pub fn validate(&self) -> Result<(), FieldError> {
        pedigree_proto::Name::new(self.name.as_str()).map_err(|e| bad("name", e.to_string()))?;
        let p = &self.pool;
        if p.terrains.is_empty() {
            return Err(bad("pool.terrains", "at least one gen-0 terrain is needed"));
        }
        for (i, t) in p.terrains.iter().enumerate() {
            t.validate(&format!("pool.terrains[{i}]"))?;
            if p.terrains[..i].contains(t) {
                return Err(bad(
                    format!("pool.terrains[{i}]"),
                    "the same genome is listed twice",
                ));
            }
        }
        if p.max_active < p.terrains.len() {
            return Err(bad(
                "pool.max_active",
                format!(
                    "{} is less than the {} gen-0 terrains",
                    p.max_active,
                    p.terrains.len()
                ),
            ));
        }
        if p.mc_low.is_nan() || p.mc_high.is_nan() || p.mc_low > p.mc_high {
            return Err(bad(
                "pool.mc_low",
                format!("{} must not exceed pool.mc_high {}", p.mc_low, p.mc_high),
            ));
        }
        if !(0.0..=1.0).contains(&p.mutation_step) {
            return Err(bad(
                "pool.mutation_step",
                format!("{} is not in [0, 1]", p.mutation_step),
            ));
        }
        if p.candidates == 0 {
            return Err(bad("pool.candidates", "must be at least 1"));
        }
        if self.workers == 0 || self.workers > 64 {
            return Err(bad("workers", format!("{} is not in 1..=64", self.workers)));
        }
        let e = &self.evaluation;
        if e.rungs == 0 || e.envs_per_rung == 0 {
            return Err(bad(
                "evaluation.rungs",
                "evaluation.rungs and evaluation.envs_per_rung must be at least 1",
            ));
        }
        if !e.along.is_off() {
            if e.along.checkpoints > 64 {
                return Err(bad(
                    "evaluation.along.checkpoints",
                    format!("{} is more than 64", e.along.checkpoints),
                ));
            }
            if e.along.rungs == 0 || e.along.envs_per_rung == 0 {
                return Err(bad(
                    "evaluation.along.rungs",
                    "evaluation.along.rungs and evaluation.along.envs_per_rung must be at least 1",
                ));
            }
        }
        if !(e.max_distance.is_finite() && e.max_distance > 0.0 && e.max_distance <= 98.0) {
            return Err(bad(
                "evaluation.max_distance",
                format!("{} m is not in (0, 98]", e.max_distance),
            ));
        }
        let j = &self.jobs;
        if j.max_attempts == 0 {
            return Err(bad("jobs.max_attempts", "must be at least 1"));
        }
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(j.lease_s) || !positive(j.progress_s) || j.progress_s * 2.0 > j.lease_s {
            return Err(bad(
                "jobs.lease_s",
                format!(
                    "jobs.lease_s ({}) must be positive and at least twice jobs.progress_s ({})",
                    j.lease_s, j.progress_s
                ),
            ));
        }
        self.control.check_listen(&self.control.listen)?;
        self.cluster.validate()?;
        if j.sims_per_terrain == 0 || j.envs_per_sim == 0 {
            return Err(bad(
                "jobs.sims_per_terrain",
                "jobs.sims_per_terrain and jobs.envs_per_sim must be at least 1",
            ));
        }
        if self.specialist.schedule.uses_bc() {
            return Err(bad("specialist.schedule", "a gen-0 specialist has no parents, so its schedule must give L_BC no weight (kind = \"constant\", weight = 0)"));
        }
        if self.limits.max_species < p.terrains.len() {
            return Err(bad(
                "limits.max_species",
                format!(
                    "{} leaves no room for the {} gen-0 specialists",
                    self.limits.max_species,
                    p.terrains.len()
                ),
            ));
        }
        // The template must make a valid job once the per-job fields are in.
        let probe = self.train_config("probe", 0, &p.terrains[..1], &[], &self.specialist);
        probe.validate().map_err(|e| {
            bad(
                format!("job.{}", e.field),
                format!(
                    "{} (in the job template, once a specialist's fields are filled in)",
                    e.message
                ),
            )
        })?;
        Ok(())
    }

    /// The job file of one training job: the template with its name, seed,
    /// terrains, parents (`(blob sha, terrain indices)`: the worker puts the
    /// unpacked checkpoint's path in place of the sha), schedule, budget
    /// and one sim group per terrain.
    pub fn train_config(
        &self,
        name: &str,
        seed: u64,
        terrains: &[TerrainGenome],
        parents: &[(String, Vec<usize>)],
        kind: &TrainKindConfig,
    ) -> TrainConfig {
        let mut c = self.job.clone();
        c.name = name.to_string();
        c.seed = seed;
        c.env.seed = seed;
        c.env.terrains = terrains.to_vec();
        c.env.num_envs = terrains.len() * self.jobs.sims_per_terrain * self.jobs.envs_per_sim;
        c.schedule = kind.schedule;
        c.budget = kind.budget.clone();
        c.experts = parents
            .iter()
            .map(|(sha, t)| pedigree_proto::ExpertConfig {
                checkpoint: pedigree_proto::CheckpointRef::Blob { blob: sha.clone() },
                terrains: t.clone(),
            })
            .collect();
        c.graph.sims = (0..terrains.len())
            .map(|t| pedigree_proto::SimGroupConfig {
                count: self.jobs.sims_per_terrain,
                envs: self.jobs.envs_per_sim,
                terrains: vec![t],
            })
            .collect();
        c
    }
}

/// The smallest valid evolution config: two gen-0 terrains, 3-iteration
/// jobs (the tests of this crate and of the runtime start from it).
pub const MINIMAL: &str = r#"
name = "t"
[[pool.terrains]]
kind = "flat"
difficulty = 0.0
[[pool.terrains]]
kind = "rough"
difficulty = 0.5
[specialist]
schedule = { kind = "constant", weight = 0.0 }
budget = { iterations = 3 }
[child]
schedule = { kind = "exp", lambda = 0.9 }
budget = { iterations = 3 }
"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_config_parses() {
        let c = EvolveConfig::from_toml_str(MINIMAL, Path::new("t.toml")).unwrap();
        assert_eq!(c.pool.terrains.len(), 2);
        let job = c.train_config(
            "s1",
            4,
            &c.pool.terrains,
            &[("ab".into(), vec![0]), ("cd".into(), vec![1])],
            &c.child,
        );
        job.validate().unwrap();
        assert_eq!(job.env.num_envs, 64);
        assert_eq!(job.graph.sims.len(), 2);
        let text = toml::to_string(&job).unwrap();
        let back = TrainConfig::from_toml_str(&text, "x").unwrap();
        assert_eq!(
            back.experts[1].checkpoint,
            pedigree_proto::CheckpointRef::Blob { blob: "cd".into() }
        );
    }

    #[test]
    fn the_shipped_evolutions_parse_and_lifelong_mutates_harder() {
        let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        for name in ["quickstart", "lifelong", "paper"] {
            let path = configs.join(format!("{name}.toml"));
            let c = EvolveConfig::from_file(&path).unwrap_or_else(|e| panic!("{name}: {e:#}"));
            let harder = c.pool.mutation_direction == MutationDirection::Harder;
            assert_eq!(harder, name == "lifelong", "{name}");
        }
    }

    #[test]
    fn a_stored_config_without_a_mutation_direction_keeps_its_text() {
        let c = EvolveConfig::from_toml_str(MINIMAL, Path::new("t.toml")).unwrap();
        assert_eq!(c.pool.mutation_direction, MutationDirection::Either);
        let text = toml::to_string(&c).unwrap();
        assert!(!text.contains("mutation_direction"), "{text}");
    }

    #[test]
    fn errors_name_the_field() {
        let bad = MINIMAL.replace("name = \"t\"\n", "name = \"t\"\n[pool]\nmc_low = 9.0\n");
        let err = EvolveConfig::from_toml_str(&bad, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("t.toml") && err.contains("pool.mc_low"),
            "{err}"
        );
        let bad = MINIMAL.replace("weight = 0.0", "weight = 1.0");
        let err = EvolveConfig::from_toml_str(&bad, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("specialist.schedule"), "{err}");
        let bad = MINIMAL.replace("difficulty = 0.5", "difficulty = 5.0");
        let err = EvolveConfig::from_toml_str(&bad, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("pool.terrains[1].difficulty"), "{err}");
    }

    #[test]
    fn an_endpoint_must_suit_the_control_plane_s_auth() {
        let with = |control: &str| {
            let text = MINIMAL.replace(
                "name = \"t\"\n",
                &format!("name = \"t\"\n[control]\n{control}\n"),
            );
            EvolveConfig::from_toml_str(&text, Path::new("t.toml"))
        };
        let c = with("").unwrap();
        assert_eq!(
            (c.control.auth, c.control.listen.as_str()),
            (ControlAuth::Run, "tls/127.0.0.1:7447")
        );
        let err = with("listen = \"tcp/0.0.0.0:7447\"")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("control.listen")
                && err.contains("tls/0.0.0.0:7447")
                && err.contains("auth"),
            "{err}"
        );
        with("listen = \"tcp/0.0.0.0:7447\"\nauth = \"none\"").unwrap();
        let err = with("auth = \"none\"").unwrap_err().to_string();
        assert!(err.contains("tcp/127.0.0.1:7447"), "{err}");
        let err = with("auth = \"open\"").unwrap_err().to_string();
        assert!(err.contains("auth") && err.contains("run"), "{err}");
        // A zenoh config of one's own decides for itself.
        with("listen = \"tcp/0.0.0.0:7447\"\nzenoh_config = \"z.json5\"").unwrap();
    }
}
