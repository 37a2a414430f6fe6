//! The training-job schema: policy architecture, PPO hyper-parameters, the
//! BC/RL blend schedule, the budget and the parents (experts) with their
//! terrain routing. One TOML file (`configs/jobs/*.toml`) holds a whole job:
//! its `[env]` table is an [`EnvConfig`].

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::config::EnvConfig;
use crate::error::{
    check_range, parse_toml, read_config_text, resolve_beside, ConfigError, FieldError,
};

/// Hidden-layer non-linearity of the actor and critic MLPs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// ELU (rsl_rl's default for legged robots).
    #[default]
    Elu,
    /// ReLU.
    Relu,
    /// tanh.
    Tanh,
}

/// How the learnable state-independent std is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StdParam {
    /// σ itself is the parameter (rsl_rl's `scalar`); clamped to stay positive.
    #[default]
    Scalar,
    /// log σ is the parameter.
    Log,
}

/// Actor-critic architecture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// Actor hidden sizes.
    pub actor_hidden: Vec<usize>,
    /// Critic hidden sizes (a separate network).
    pub critic_hidden: Vec<usize>,
    /// Hidden non-linearity.
    pub activation: Activation,
    /// Initial σ of every action dimension.
    pub init_std: f32,
    /// Parameterisation of the state-independent σ.
    pub std_param: StdParam,
    /// σ from a linear head on the actor's last hidden layer (log σ,
    /// clamped) instead of a state-independent parameter.
    pub state_dependent_std: bool,
    /// Normalise observations by their running mean and std (the statistics
    /// are kept and saved either way).
    pub normalize_obs: bool,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            actor_hidden: vec![256, 128, 64],
            critic_hidden: vec![256, 128, 64],
            activation: Activation::Elu,
            init_std: 1.0,
            std_param: StdParam::Scalar,
            state_dependent_std: false,
            normalize_obs: true,
        }
    }
}

/// Learning-rate rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// rsl_rl's adaptive rule: ÷1.5 when KL > 2·target, ×1.5 when KL < target/2.
    #[default]
    Adaptive,
    /// Constant learning rate.
    Fixed,
}

/// PPO hyper-parameters; defaults are rsl_rl's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Rollout length per env per iteration.
    pub steps_per_env: usize,
    /// Passes over the rollout per update.
    pub epochs: usize,
    /// Minibatches per epoch.
    pub minibatches: usize,
    /// Surrogate and value clip ε.
    pub clip: f32,
    /// Discount γ.
    pub gamma: f32,
    /// GAE λ.
    pub lam: f32,
    /// Value-loss coefficient β.
    pub value_coef: f32,
    /// Clip the value loss around the rollout's values.
    pub clip_value: bool,
    /// Entropy bonus coefficient.
    pub entropy_coef: f32,
    /// Global gradient-norm clip.
    pub max_grad_norm: f32,
    /// Initial (or fixed) Adam learning rate.
    pub learning_rate: f64,
    /// Learning-rate rule.
    pub lr_schedule: LrSchedule,
    /// KL target of the adaptive rule.
    pub desired_kl: f64,
    /// The paper's `c` in `L_RL = L_surr − c·KL[π_old‖π] + β·L_value`, here
    /// added as a penalty `+c·KL` on the minimised loss (0 = rsl_rl).
    pub kl_coef: f32,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            steps_per_env: 24,
            epochs: 5,
            minibatches: 4,
            clip: 0.2,
            gamma: 0.99,
            lam: 0.95,
            value_coef: 1.0,
            clip_value: true,
            entropy_coef: 0.005,
            max_grad_norm: 1.0,
            learning_rate: 1e-3,
            lr_schedule: LrSchedule::Adaptive,
            desired_kl: 0.01,
            kl_coef: 0.0,
        }
    }
}

/// The weight `w_i` of `L_BC` in `L = w_i·L_BC + (1 − w_i)·L_RL` at learner
/// iteration `i` (counted from 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum BlendSchedule {
    /// `w_i = λ^i` (the paper's BC decay rate λ).
    Exp {
        /// λ in (0, 1].
        lambda: f64,
    },
    /// `w_i = weight` (1 = pure BC, 0 = pure RL).
    Constant {
        /// The constant weight in [0, 1].
        weight: f64,
    },
    /// `w_i = 1` for `i < k`, then 0.
    Step {
        /// First iteration of pure RL.
        k: u64,
    },
    /// `w_i = 1 − i/k` until `k`, then 0.
    Linear {
        /// Iteration at which the weight reaches 0.
        k: u64,
    },
}

impl Default for BlendSchedule {
    fn default() -> Self {
        BlendSchedule::Constant { weight: 0.0 }
    }
}

impl BlendSchedule {
    /// `w_i`.
    pub fn weight(&self, i: u64) -> f64 {
        match *self {
            BlendSchedule::Exp { lambda } => lambda.powf(i as f64),
            BlendSchedule::Constant { weight } => weight,
            BlendSchedule::Step { k } => {
                if i < k {
                    1.0
                } else {
                    0.0
                }
            }
            BlendSchedule::Linear { k } => {
                if k == 0 || i >= k {
                    0.0
                } else {
                    1.0 - i as f64 / k as f64
                }
            }
        }
    }

    /// Whether any iteration gives BC a non-zero weight (so experts are needed).
    pub fn uses_bc(&self) -> bool {
        match *self {
            BlendSchedule::Exp { lambda } => lambda > 0.0,
            BlendSchedule::Constant { weight } => weight > 0.0,
            BlendSchedule::Step { k } | BlendSchedule::Linear { k } => k > 0,
        }
    }

    /// The transition point: the first iteration whose `w_i` is below 0.5
    /// (where RL takes over). `None` when BC never gives way (constant ≥ 0.5,
    /// or λ = 1); `Some(0)` for a schedule that starts below 0.5.
    pub fn transition(&self) -> Option<u64> {
        match *self {
            BlendSchedule::Exp { lambda } => {
                if lambda >= 1.0 {
                    None
                } else if lambda <= 0.0 {
                    Some(1)
                } else {
                    // λ^i < 0.5 ⇔ i > ln 0.5 / ln λ; step past float ties.
                    let bound = 0.5f64.ln() / lambda.ln();
                    let mut i = bound.floor().max(0.0) as u64;
                    while self.weight(i) >= 0.5 {
                        i += 1;
                    }
                    while i > 0 && self.weight(i - 1) < 0.5 {
                        i -= 1;
                    }
                    Some(i)
                }
            }
            BlendSchedule::Constant { weight } => (weight < 0.5).then_some(0),
            BlendSchedule::Step { k } => Some(k),
            // 1 − i/k < 0.5 ⇔ i > k/2.
            BlendSchedule::Linear { k } => Some(if k == 0 { 0 } else { k / 2 + 1 }),
        }
    }

    /// The `exp` schedule whose transition point is `iteration` (≥ 1):
    /// λ = 0.5^(1/(t − ½)) puts λ^(t−1) above one half and λ^t below.
    pub fn exp_with_transition(iteration: u64) -> BlendSchedule {
        let t = iteration.max(1) as f64;
        BlendSchedule::Exp {
            lambda: 0.5f64.powf(1.0 / (t - 0.5)),
        }
    }

    fn validate(&self) -> Result<(), FieldError> {
        match *self {
            BlendSchedule::Exp { lambda } => check_range("schedule.lambda", lambda, 0.0, 1.0),
            BlendSchedule::Constant { weight } => check_range("schedule.weight", weight, 0.0, 1.0),
            BlendSchedule::Step { .. } | BlendSchedule::Linear { .. } => Ok(()),
        }
    }
}

/// When a job stops: whichever limit comes first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BudgetConfig {
    /// Learner iterations.
    pub iterations: u64,
    /// Wall-clock minutes (none = no limit).
    pub max_minutes: Option<f64>,
    /// Env steps over all envs (none = no limit).
    pub env_steps: Option<u64>,
}

impl Default for BudgetConfig {
    fn default() -> Self {
        BudgetConfig {
            iterations: 1500,
            max_minutes: None,
            env_steps: None,
        }
    }
}

/// Where a checkpoint is. In a job file it is a path (a manifest such as
/// `…/ckpt_000100.json`, or its folder's `latest.json`); in the job an
/// evolution's manager hands a worker it is a blob of the run's store,
/// `{ blob = "<sha256>" }`, which the worker fetches, unpacks and replaces
/// by the path before it launches the job.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CheckpointRef {
    /// A manifest (or a checkpoints folder's `latest.json`) on this host.
    Path(PathBuf),
    /// A checkpoint bundle in the run's blob store.
    Blob {
        /// Its sha256, hex.
        blob: String,
    },
}

impl CheckpointRef {
    /// The manifest to load; a blob is an error naming `field` (only a
    /// worker resolves blobs).
    pub fn local(&self, field: &str) -> Result<&Path, FieldError> {
        match self {
            CheckpointRef::Path(p) => Ok(p),
            CheckpointRef::Blob { blob } => Err(FieldError {
                field: field.to_string(),
                message: format!(
                    "names blob {blob} of a run's store; only `pedigree worker` resolves blobs (give a manifest path)"
                ),
            }),
        }
    }
}

impl From<PathBuf> for CheckpointRef {
    fn from(p: PathBuf) -> CheckpointRef {
        CheckpointRef::Path(p)
    }
}

impl std::fmt::Display for CheckpointRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CheckpointRef::Path(p) => write!(f, "{}", p.display()),
            CheckpointRef::Blob { blob } => write!(f, "blob {blob}"),
        }
    }
}

/// One parent: a checkpoint and the terrains (indices into `env.terrains`)
/// whose envs it labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpertConfig {
    /// Its checkpoint.
    pub checkpoint: CheckpointRef,
    /// Indices into `env.terrains` routed to this parent.
    pub terrains: Vec<usize>,
}

impl ExpertConfig {
    /// The manifest of this parent, expert `index` of the job in `file`; a
    /// blob is an error naming the field.
    pub fn manifest(&self, index: usize, file: &Path) -> Result<&Path, ConfigError> {
        let field = format!("experts[{index}].checkpoint");
        self.checkpoint.local(&field).map_err(|e| e.in_file(file))
    }
}

/// A group of identical sim actors of the process graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimGroupConfig {
    /// Actors in the group.
    #[serde(default = "one")]
    pub count: usize,
    /// Envs per actor (`B`).
    pub envs: usize,
    /// Indices into `env.terrains` the actor's envs cycle through (empty:
    /// all of them).
    #[serde(default)]
    pub terrains: Vec<usize>,
}

fn one() -> usize {
    1
}

/// The job as a process graph (`pedigree launch`): sim actors, supervision
/// and the learner's waits. `pedigree train` ignores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraphConfig {
    /// Sim actor groups; empty means one actor holding `env.num_envs` envs
    /// on every terrain.
    pub sims: Vec<SimGroupConfig>,
    /// Lanes per sim actor: its envs split into this many batches that join
    /// as actors of their own (ids `id`, `id + 1`, …), so the sim steps one
    /// lane while the learner serves another. 1: the actor and the learner
    /// take turns.
    pub lanes: usize,
    /// How long the learner waits at the end of an iteration for the
    /// experts' labels, s.
    pub label_timeout_s: f64,
    /// How long the learner waits for a sim actor's step before dropping
    /// it (a live actor that stopped answering), s.
    pub actor_timeout_s: f64,
    /// How long a sim or expert actor waits for the learner at start, s.
    pub connect_timeout_s: f64,
    /// Restarts of one crashed sim or expert actor before the launcher
    /// gives up on it.
    pub restart_limit: u32,
    /// First restart delay, s; doubled at each restart of the same actor.
    pub restart_backoff_s: f64,
    /// Where every process of the graph serves its metrics for Prometheus
    /// (`HOST:FIRST-LAST`, each process taking the first free port; give
    /// as many ports as processes). None by default; `pedigree launch
    /// --metrics-addr` overrides it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub metrics_addr: Option<crate::MetricsAddr>,
}

impl Default for GraphConfig {
    fn default() -> Self {
        GraphConfig {
            sims: Vec::new(),
            lanes: 1,
            label_timeout_s: 30.0,
            actor_timeout_s: 60.0,
            connect_timeout_s: 60.0,
            restart_limit: 5,
            restart_backoff_s: 0.5,
            metrics_addr: None,
        }
    }
}

/// One sim actor of the graph: its id, env count and terrain indices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimActorPlan {
    /// Actor id (0-based, in file order); its lanes take `id..id + lanes`.
    pub id: u32,
    /// Envs `B`, over all lanes.
    pub envs: usize,
    /// Lanes (`graph.lanes`).
    pub lanes: usize,
    /// Indices into `env.terrains`.
    pub terrains: Vec<usize>,
}

/// A whole training job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Run name: output goes to `runs/<name>/`.
    pub name: String,
    /// Seed of the learner (policy init, sampling, minibatches); the envs
    /// have their own `env.seed`.
    pub seed: u64,
    /// Sim threads stepping the envs.
    pub threads: usize,
    /// Torch intra-op threads. 1 by default: at these network sizes a
    /// second thread buys less in the update than its spin-waiting costs
    /// the sim threads during collection.
    pub torch_threads: usize,
    /// Checkpoint every this many iterations (and at the end).
    pub checkpoint_every: u64,
    /// The envs.
    pub env: EnvConfig,
    /// Actor-critic architecture.
    pub policy: PolicyConfig,
    /// PPO hyper-parameters.
    pub ppo: PpoConfig,
    /// BC/RL blend.
    pub schedule: BlendSchedule,
    /// Stop conditions.
    pub budget: BudgetConfig,
    /// Parents for BC (empty for a gen-0 specialist).
    pub experts: Vec<ExpertConfig>,
    /// Start the student from this checkpoint's weights and observation
    /// statistics (fresh optimiser, iteration 0) instead of a random
    /// initialisation: e.g. pure RL from a parent. Its `[policy]` must
    /// match this job's.
    pub init_from: Option<CheckpointRef>,
    /// The process graph (`pedigree launch`).
    pub graph: GraphConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            name: "train".into(),
            seed: 0,
            threads: 2,
            torch_threads: 1,
            checkpoint_every: 50,
            env: EnvConfig::default(),
            policy: PolicyConfig::default(),
            ppo: PpoConfig::default(),
            schedule: BlendSchedule::default(),
            budget: BudgetConfig::default(),
            experts: Vec::new(),
            init_from: None,
            graph: GraphConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Reads and validates a job file; relative paths in it (URDF, expert
    /// checkpoints) are taken from the file's folder.
    pub fn from_file(path: impl AsRef<Path>) -> Result<TrainConfig, ConfigError> {
        let path = path.as_ref();
        let mut cfg = TrainConfig::from_toml_str(&read_config_text(path)?, path)?;
        if let Some(urdf) = &mut cfg.env.robot.urdf {
            resolve_beside(path, urdf);
        }
        let refs = cfg.experts.iter_mut().map(|e| &mut e.checkpoint);
        for r in refs.chain(cfg.init_from.as_mut()) {
            if let CheckpointRef::Path(p) = r {
                resolve_beside(path, p);
            }
        }
        Ok(cfg)
    }

    /// This config with its file paths (URDF, expert and warm-start
    /// checkpoints) made absolute, taken from the working directory: what
    /// a run folder keeps, so its `config.toml` works from anywhere.
    pub fn with_absolute_paths(&self) -> TrainConfig {
        let absolute = |p: &mut PathBuf| {
            if let Ok(a) = std::path::absolute(&*p) {
                *p = a;
            }
        };
        let mut cfg = self.clone();
        if let Some(urdf) = &mut cfg.env.robot.urdf {
            absolute(urdf);
        }
        let refs = cfg.experts.iter_mut().map(|e| &mut e.checkpoint);
        for r in refs.chain(cfg.init_from.as_mut()) {
            if let CheckpointRef::Path(p) = r {
                absolute(p);
            }
        }
        cfg
    }

    /// Parses and validates TOML; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: impl AsRef<Path>) -> Result<TrainConfig, ConfigError> {
        let origin = origin.as_ref();
        let cfg: TrainConfig = parse_toml(text, origin)?;
        cfg.validate().map_err(|e| e.in_file(origin))?;
        Ok(cfg)
    }

    /// Why `[[graph.sims]]` and `env.num_envs` disagree, if they do: the
    /// process graph then steps another number of envs than `pedigree
    /// train` does, which is allowed (the groups size the graph) but
    /// easily left behind when only `num_envs` is changed.
    pub fn graph_envs_mismatch(&self) -> Option<String> {
        if self.graph.sims.is_empty() {
            return None;
        }
        let graph: usize = self.graph.sims.iter().map(|g| g.count * g.envs).sum();
        (graph != self.env.num_envs).then(|| {
            format!(
                "`[[graph.sims]]` hold {graph} envs and `env.num_envs` is {}: \
                 `pedigree train` steps {} envs, the process graph {graph}",
                self.env.num_envs, self.env.num_envs
            )
        })
    }

    /// The sim actors the graph spawns, ids in file order.
    pub fn sim_actors(&self) -> Vec<SimActorPlan> {
        let all: Vec<usize> = (0..self.env.terrains.len()).collect();
        let lanes = self.graph.lanes;
        if self.graph.sims.is_empty() {
            return vec![SimActorPlan {
                id: 0,
                envs: self.env.num_envs,
                lanes,
                terrains: all,
            }];
        }
        let mut out = Vec::new();
        for g in &self.graph.sims {
            for _ in 0..g.count {
                out.push(SimActorPlan {
                    id: (out.len() * lanes) as u32,
                    envs: g.envs,
                    lanes,
                    terrains: if g.terrains.is_empty() {
                        all.clone()
                    } else {
                        g.terrains.clone()
                    },
                });
            }
        }
        out
    }

    /// Checks every range and cross-field rule; errors name the dotted field.
    pub fn validate(&self) -> Result<(), FieldError> {
        let bad = |field: &str, message: String| FieldError {
            field: field.into(),
            message,
        };
        // The run folder and, as a process graph, the job's services.
        crate::Name::new(self.name.as_str()).map_err(|e| bad("name", e.to_string()))?;
        check_range("threads", self.threads, 1, 256)?;
        check_range("torch_threads", self.torch_threads, 1, 256)?;
        check_range("checkpoint_every", self.checkpoint_every, 1, u64::MAX)?;
        self.env.validate().map_err(|e| FieldError {
            field: format!("env.{}", e.field),
            message: e.message,
        })?;
        let p = &self.policy;
        for (name, sizes) in [
            ("actor_hidden", &p.actor_hidden),
            ("critic_hidden", &p.critic_hidden),
        ] {
            if sizes.is_empty() {
                return Err(bad(
                    &format!("policy.{name}"),
                    "at least one hidden layer".into(),
                ));
            }
            for (i, &s) in sizes.iter().enumerate() {
                check_range(&format!("policy.{name}[{i}]"), s, 1, 16_384)?;
            }
        }
        check_range("policy.init_std", p.init_std, 1e-4, 100.0)?;
        let o = &self.ppo;
        check_range("ppo.steps_per_env", o.steps_per_env, 1, 100_000)?;
        check_range("ppo.epochs", o.epochs, 1, 1000)?;
        check_range("ppo.minibatches", o.minibatches, 1, 1 << 20)?;
        let batch = o.steps_per_env * self.env.num_envs;
        if o.minibatches > batch {
            return Err(bad(
                "ppo.minibatches",
                format!(
                    "{} minibatches but a rollout holds only {batch} samples (steps_per_env × env.num_envs)",
                    o.minibatches
                ),
            ));
        }
        check_range("ppo.clip", o.clip, 0.0, 10.0)?;
        check_range("ppo.gamma", o.gamma, 0.0, 1.0)?;
        check_range("ppo.lam", o.lam, 0.0, 1.0)?;
        check_range("ppo.value_coef", o.value_coef, 0.0, 1e3)?;
        check_range("ppo.entropy_coef", o.entropy_coef, -1.0, 1.0)?;
        check_range("ppo.max_grad_norm", o.max_grad_norm, 1e-6, 1e6)?;
        check_range("ppo.learning_rate", o.learning_rate, 1e-8, 1.0)?;
        check_range("ppo.desired_kl", o.desired_kl, 1e-6, 10.0)?;
        check_range("ppo.kl_coef", o.kl_coef, 0.0, 1e3)?;
        self.schedule.validate()?;
        check_range("budget.iterations", self.budget.iterations, 1, u64::MAX)?;
        if let Some(m) = self.budget.max_minutes {
            check_range("budget.max_minutes", m, 1e-3, 1e7)?;
        }
        let n = self.env.terrains.len();
        let mut owner = vec![None; n];
        for (i, e) in self.experts.iter().enumerate() {
            if e.terrains.is_empty() {
                return Err(bad(
                    &format!("experts[{i}].terrains"),
                    "an expert must label at least one terrain".into(),
                ));
            }
            for &t in &e.terrains {
                if t >= n {
                    return Err(bad(
                        &format!("experts[{i}].terrains"),
                        format!("terrain index {t} but env.terrains has {n} entries"),
                    ));
                }
                if let Some(j) = owner[t] {
                    return Err(bad(
                        &format!("experts[{i}].terrains"),
                        format!("terrain {t} is already routed to experts[{j}]"),
                    ));
                }
                owner[t] = Some(i);
            }
        }
        if self.schedule.uses_bc() && self.experts.is_empty() {
            return Err(bad(
                "schedule",
                "the schedule gives L_BC weight but no [[experts]] are configured".into(),
            ));
        }
        let g = &self.graph;
        check_range("graph.lanes", g.lanes, 1, 8)?;
        if g.sims.is_empty() && g.lanes > self.env.num_envs {
            return Err(bad(
                "graph.lanes",
                format!(
                    "{} lanes but the one sim actor has env.num_envs = {} envs (a lane needs one)",
                    g.lanes, self.env.num_envs
                ),
            ));
        }
        for (i, sg) in g.sims.iter().enumerate() {
            check_range(&format!("graph.sims[{i}].count"), sg.count, 1, 256)?;
            check_range(&format!("graph.sims[{i}].envs"), sg.envs, 1, 65_536)?;
            if g.lanes > sg.envs {
                return Err(bad(
                    &format!("graph.sims[{i}].envs"),
                    format!(
                        "{} envs cannot fill graph.lanes = {} lanes",
                        sg.envs, g.lanes
                    ),
                ));
            }
            for &t in &sg.terrains {
                if t >= n {
                    return Err(bad(
                        &format!("graph.sims[{i}].terrains"),
                        format!("terrain index {t} but env.terrains has {n} entries"),
                    ));
                }
            }
        }
        check_range("graph.label_timeout_s", g.label_timeout_s, 0.1, 3600.0)?;
        check_range("graph.actor_timeout_s", g.actor_timeout_s, 0.1, 3600.0)?;
        check_range("graph.connect_timeout_s", g.connect_timeout_s, 0.1, 3600.0)?;
        check_range("graph.restart_limit", g.restart_limit, 0, 1000)?;
        check_range("graph.restart_backoff_s", g.restart_backoff_s, 0.0, 600.0)?;
        Ok(())
    }

    /// The expert index routed to each terrain (`None` = unlabelled).
    pub fn routing(&self) -> Vec<Option<usize>> {
        let mut r = vec![None; self.env.terrains.len()];
        for (i, e) in self.experts.iter().enumerate() {
            for &t in &e.terrains {
                r[t] = Some(i);
            }
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_folders_copy_names_its_files_absolutely() {
        let mut cfg = TrainConfig::default();
        cfg.env.robot.urdf = Some("configs/jobs/../../robots/a1.urdf".into());
        cfg.init_from = Some(CheckpointRef::Path("runs/p/latest.json".into()));
        cfg.experts.push(crate::ExpertConfig {
            checkpoint: CheckpointRef::Blob { blob: "ab".into() },
            terrains: vec![0],
        });
        let abs = cfg.with_absolute_paths();
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(
            abs.env.robot.urdf.unwrap(),
            cwd.join("configs/jobs/../../robots/a1.urdf")
        );
        assert_eq!(
            abs.init_from,
            Some(CheckpointRef::Path(cwd.join("runs/p/latest.json")))
        );
        // A blob is no path: left as it is.
        assert_eq!(abs.experts, cfg.experts);
    }

    #[test]
    fn schedules_give_their_weights() {
        let e = BlendSchedule::Exp { lambda: 0.9 };
        assert_eq!(e.weight(0), 1.0);
        assert_eq!(e.weight(3), 0.9f64.powf(3.0));
        assert_eq!(BlendSchedule::Constant { weight: 0.25 }.weight(77), 0.25);
        let s = BlendSchedule::Step { k: 5 };
        assert_eq!((s.weight(4), s.weight(5)), (1.0, 0.0));
        let l = BlendSchedule::Linear { k: 4 };
        let w: Vec<f64> = (0..6).map(|i| l.weight(i)).collect();
        assert_eq!(w, [1.0, 0.75, 0.5, 0.25, 0.0, 0.0]);
    }

    #[test]
    fn transition_points_are_where_the_weight_first_drops_below_half() {
        let brute = |s: &BlendSchedule| (0..100_000u64).find(|&i| s.weight(i) < 0.5);
        let mut schedules = vec![
            BlendSchedule::Constant { weight: 1.0 },
            BlendSchedule::Constant { weight: 0.5 },
            BlendSchedule::Constant { weight: 0.0 },
            BlendSchedule::Exp { lambda: 1.0 },
            BlendSchedule::Exp { lambda: 0.5 },
            BlendSchedule::Exp { lambda: 0.99 },
            BlendSchedule::Step { k: 0 },
            BlendSchedule::Step { k: 37 },
            BlendSchedule::Linear { k: 0 },
            BlendSchedule::Linear { k: 1 },
            BlendSchedule::Linear { k: 4 },
            BlendSchedule::Linear { k: 101 },
        ];
        for t in [1, 2, 3, 10, 17, 200, 999, 1000, 5000] {
            let s = BlendSchedule::exp_with_transition(t);
            assert_eq!(s.transition(), Some(t), "{s:?}");
            schedules.push(s);
        }
        for s in schedules {
            assert_eq!(s.transition(), brute(&s), "{s:?}");
        }
    }

    #[test]
    fn job_toml_parses_with_schedule_and_experts() {
        let cfg = TrainConfig::from_toml_str(
            r#"
            name = "child"
            [env]
            num_envs = 4
            [[env.terrains]]
            kind = "flat"
            difficulty = 0.0
            [[env.terrains]]
            kind = "rough"
            difficulty = 0.5
            [schedule]
            kind = "exp"
            lambda = 0.95
            [[experts]]
            checkpoint = "a.json"
            terrains = [0]
            "#,
            "job.toml",
        )
        .unwrap();
        assert_eq!(cfg.schedule, BlendSchedule::Exp { lambda: 0.95 });
        assert_eq!(cfg.routing(), vec![Some(0), None]);
    }

    #[test]
    fn a_checkpoint_is_a_path_or_a_blob_and_only_a_path_loads() {
        let text = r#"
            [[env.terrains]]
            kind = "flat"
            difficulty = 0.0
            [[env.terrains]]
            kind = "rough"
            difficulty = 0.5
            [[experts]]
            checkpoint = "a.json"
            terrains = [0]
            [[experts]]
            checkpoint = { blob = "ab12" }
            terrains = [1]
            "#;
        let cfg = TrainConfig::from_toml_str(text, "job.toml").unwrap();
        assert_eq!(
            cfg.experts[0].checkpoint,
            CheckpointRef::Path("a.json".into())
        );
        let blob = &cfg.experts[1].checkpoint;
        assert_eq!(
            blob,
            &CheckpointRef::Blob {
                blob: "ab12".into()
            }
        );
        assert_eq!(
            cfg.experts[0].checkpoint.local("x").unwrap(),
            Path::new("a.json")
        );
        let err = blob
            .local("experts[1].checkpoint")
            .unwrap_err()
            .in_file("job.toml");
        assert!(err.to_string().contains("experts[1].checkpoint"), "{err}");
        assert!(err.to_string().contains("ab12"), "{err}");
        // Both forms survive the trip through the text a manager sends.
        let back = TrainConfig::from_toml_str(&toml::to_string(&cfg).unwrap(), "back").unwrap();
        assert_eq!(back.experts, cfg.experts);
    }

    #[test]
    fn errors_name_the_field() {
        let err = |text: &str| {
            TrainConfig::from_toml_str(text, "job.toml")
                .unwrap_err()
                .to_string()
        };
        assert!(err("[ppo]\nclip = -1").contains("`ppo.clip`"));
        assert!(err("[schedule]\nkind = \"exp\"\nlambda = 2").contains("`schedule.lambda`"));
        assert!(err("[schedule]\nkind = \"constant\"\nweight = 1").contains("no [[experts]]"));
        assert!(err("[env]\nnum_envs = 0").contains("`env.num_envs`"));
        assert!(
            err("[[experts]]\ncheckpoint = \"x\"\nterrains = [3]").contains("experts[0].terrains")
        );
        assert!(err("[policy]\nactor_hidden = []").contains("policy.actor_hidden"));
        assert!(err("name = \"../x\"").contains("`name`"));
    }

    #[test]
    fn graph_groups_that_hold_other_than_num_envs_are_reported() {
        let job = |text: &str| TrainConfig::from_toml_str(text, "job.toml").unwrap();
        let sims = "[[graph.sims]]\ncount = 2\nenvs = 32\n";
        assert_eq!(
            job(&format!("[env]\nnum_envs = 64\n{sims}")).graph_envs_mismatch(),
            None
        );
        // No groups: the graph is one actor of `num_envs`.
        assert_eq!(job("[env]\nnum_envs = 128\n").graph_envs_mismatch(), None);
        let why = job(&format!("[env]\nnum_envs = 128\n{sims}"))
            .graph_envs_mismatch()
            .unwrap();
        assert!(
            why.contains("hold 64 envs") && why.contains("`env.num_envs` is 128"),
            "{why}"
        );
    }

    #[test]
    fn lanes_take_consecutive_ids_and_must_fit_the_envs() {
        let cfg = TrainConfig::from_toml_str(
            "[graph]\nlanes = 2\n[[graph.sims]]\ncount = 3\nenvs = 4\n",
            "job.toml",
        )
        .unwrap();
        let plans = cfg.sim_actors();
        let ids: Vec<u32> = plans.iter().map(|p| p.id).collect();
        assert_eq!(ids, [0, 2, 4]);
        assert!(plans.iter().all(|p| p.lanes == 2 && p.envs == 4));
        let err = |text: &str| {
            TrainConfig::from_toml_str(text, "job.toml")
                .unwrap_err()
                .to_string()
        };
        assert!(err("[graph]\nlanes = 0").contains("`graph.lanes`"));
        assert!(err("[env]\nnum_envs = 2\n[graph]\nlanes = 3").contains("`graph.lanes`"));
        assert!(
            err("[graph]\nlanes = 3\n[[graph.sims]]\nenvs = 2\n").contains("`graph.sims[0].envs`")
        );
    }
}
