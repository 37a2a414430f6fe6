//! The in-process training loop: step the envs, query the student, fill the
//! storage, have the parents label it ([`Labeller`]), update. The envs come
//! in through [`VecEnvironment`], so the learner process can feed the same
//! loop from shared memory instead of a local `VecEnv`.

use std::collections::VecDeque;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use pedigree_proto::{BlendSchedule, RecentEnds};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::checkpoint::{self, EnvSpec, FileRef, Provenance, SaveRequest, TrainState};
use crate::error::LearnError;
use crate::label::{to_vec, Expert, InProcessParents, Labeller};
use crate::ppo::{Ppo, UpdateStats};
use crate::storage::{RolloutStorage, StepRecord};

/// Buffers one env step writes into (`N` envs).
pub struct EnvStepBuffers<'a> {
    /// Next observations `[N, D]` (after automatic resets).
    pub obs: &'a mut [f32],
    /// Rewards `[N]`.
    pub reward: &'a mut [f32],
    /// 1 where the episode terminated.
    pub terminated: &'a mut [u8],
    /// 1 where it was cut off by the time limit.
    pub truncated: &'a mut [u8],
}

/// A batch of `N` envs that reset themselves when an episode ends: what
/// stepping needs. What outlives episodes is [`Curricula`].
pub trait VecEnvironment {
    /// Envs `N`.
    fn num_envs(&self) -> usize;
    /// Observation and action sizes and the layout hash.
    fn spec(&self) -> EnvSpec;
    /// Writes the current observations `[N, D]`.
    fn observe(&mut self, obs: &mut [f32]) -> Result<(), LearnError>;
    /// Terrain (group) id of each env, which routes it to a parent.
    fn groups(&self, ids: &mut [u32]);

    /// Row ranges that step apart (one per sim actor): the runner acts on
    /// each as soon as its step is done, with no barrier across them. The
    /// default is one segment of all envs: an env in this process.
    fn segments(&self) -> Vec<Range<usize>> {
        std::iter::once(0..self.num_envs()).collect()
    }

    /// Hands over the actions of segment `segment` (its rows of the full
    /// `[N, A]` buffer). The default does nothing: a one-segment env steps
    /// in [`VecEnvironment::wait_step`].
    fn submit(&mut self, segment: usize, actions: &[f32]) -> Result<(), LearnError> {
        let _ = (segment, actions);
        Ok(())
    }

    /// Waits until one submitted segment has stepped and writes its rows of
    /// `out`; `actions` is the full `[N, A]` buffer. A one-segment env steps
    /// every env with its slice of `actions` here and returns
    /// `SegmentStep::Stepped(0)`.
    fn wait_step(
        &mut self,
        actions: &[f32],
        out: EnvStepBuffers<'_>,
    ) -> Result<SegmentStep, LearnError>;

    /// Called before each rollout. Envs whose membership changes (sim
    /// actors joining or leaving) reshape here and return, for each row of
    /// the new layout, the row it had before (`None` for new envs); the
    /// runner then re-reads observations and groups.
    fn begin_iteration(&mut self) -> Result<Option<Vec<Option<usize>>>, LearnError> {
        Ok(None)
    }

    /// The labeller of envs whose parents run elsewhere (expert
    /// processes); `None` (the default) and the runner labels with its
    /// in-process parents.
    fn labeller(&mut self) -> Option<&mut dyn Labeller> {
        None
    }
}

/// What an env carries across episodes (curricula, counters): kept in
/// checkpoints, kept through the restart at each, and reported as the
/// figures of the training log.
pub trait Curricula {
    /// Starts a fresh episode in every env, seeded by `epoch` and the env's
    /// own seed, keeping the state of [`Curricula::state`]. The runner
    /// calls it at each checkpoint of envs that cannot save their episodes
    /// ([`Curricula::save_episodes`]), so that a run resumed from one
    /// continues exactly as the run that wrote it.
    fn restart(&mut self, epoch: u64) -> Result<(), LearnError>;
    /// Writes every env's whole state (physics, episode clocks, random
    /// streams) into files named `<stem>.…` in `dir`, so that a resumed
    /// run goes on with the episodes in progress instead of cutting them at
    /// each checkpoint. Returns the files and what
    /// [`Curricula::load_episodes`] needs to read them; `None` (the
    /// default) where these envs cannot, and the runner restarts them.
    fn save_episodes(
        &mut self,
        _dir: &Path,
        _stem: &str,
    ) -> Result<Option<SavedEpisodes>, LearnError> {
        Ok(None)
    }
    /// Restores [`Curricula::save_episodes`]'s files from `dir`, refusing
    /// any whose size or hash is not the one saved
    /// ([`checkpoint::read_file_ref`] checks both). Returns, for each env
    /// now, the env of the save whose episode it goes on with, or `None`
    /// where it starts a fresh one (a sim actor that was not there, say).
    fn load_episodes(
        &mut self,
        _dir: &Path,
        _saved: &SavedEpisodes,
    ) -> Result<Vec<Option<usize>>, LearnError> {
        Err(LearnError::TrainState(
            "the checkpoint saved its envs' episodes, and these envs cannot load them".into(),
        ))
    }
    /// What outlives episodes (curricula, counters), for checkpoints.
    fn state(&self) -> serde_json::Value;
    /// Restores [`Curricula::state`].
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), LearnError>;
    /// Named scalars to log (e.g. per-terrain scores).
    fn metrics(&self) -> Vec<(String, f64)>;
    /// The headline score the progress bar shows.
    fn score(&self) -> f64;
}

/// What [`VecEnvironment::wait_step`] reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegmentStep {
    /// The segment stepped; its rows of the buffers are written.
    Stepped(usize),
    /// The segment's envs are gone (a sim actor died): its rollout of this
    /// iteration is discarded.
    Lost(usize),
}

/// What the runner needs beyond the learner and the envs.
#[derive(Debug, Clone)]
pub struct RunnerConfig {
    /// Run name (provenance).
    pub run: String,
    /// BC/RL blend.
    pub schedule: BlendSchedule,
    /// Learner seed.
    pub seed: u64,
    /// Code revision (provenance).
    pub code_revision: String,
    /// Weights sha256 of parents that label from outside the runner (expert
    /// processes), recorded in the provenance after the in-process experts'.
    pub external_parents: Vec<String>,
}

/// One iteration's figures.
#[derive(Debug, Clone)]
pub struct IterationReport {
    /// Iterations completed (this one included).
    pub iteration: u64,
    /// Env steps consumed in total.
    pub env_steps: u64,
    /// Samples this iteration trained on (`T·N`, less any lost segment's).
    pub samples: usize,
    /// Envs this iteration trained on.
    pub envs: usize,
    /// Loss terms and schedule state.
    pub update: UpdateStats,
    /// Mean per-step reward of the rollout.
    pub mean_reward: f64,
    /// Mean return of the last 100 finished episodes (NaN before the first).
    pub mean_return: f64,
    /// Mean length of the last 100 finished episodes, in steps.
    pub mean_episode_length: f64,
    /// Seconds collecting.
    pub collect_s: f64,
    /// Seconds updating.
    pub update_s: f64,
    /// The envs' metrics.
    pub metrics: Vec<(String, f64)>,
    /// The envs' headline score.
    pub score: f64,
}

impl IterationReport {
    /// Env steps per second of this iteration (collection and update).
    pub fn steps_per_s(&self) -> f64 {
        self.samples as f64 / (self.collect_s + self.update_s).max(1e-9)
    }

    /// Every scalar as `(name, value)`, in a fixed order (CSV columns).
    pub fn scalars(&self) -> Vec<(String, f64)> {
        use crate::log::column;
        let u = &self.update;
        let mut v: Vec<(String, f64)> = [
            (column::ITERATION, self.iteration as f64),
            (column::ENV_STEPS, self.env_steps as f64),
            (column::ENVS, self.envs as f64),
            (column::BC_WEIGHT, u.bc_weight),
            (column::BC_MU_LOSS, u.bc_mu),
            (column::BC_SIGMA_LOSS, u.bc_sigma),
            (column::SURROGATE_LOSS, u.surrogate),
            (column::VALUE_LOSS, u.value),
            (column::ENTROPY, u.entropy),
            (column::KL, u.kl),
            (column::LEARNING_RATE, u.learning_rate),
            (column::GRAD_NORM, u.grad_norm),
            (column::MEAN_STD, u.mean_std),
            (column::LABELLED_FRACTION, u.labelled),
            (column::MEAN_STEP_REWARD, self.mean_reward),
            (column::MEAN_RETURN, self.mean_return),
            (column::MEAN_EPISODE_LENGTH, self.mean_episode_length),
            (column::STEPS_PER_S, self.steps_per_s()),
            (column::COLLECT_S, self.collect_s),
            (column::UPDATE_S, self.update_s),
            (column::SCORE, self.score),
        ]
        .into_iter()
        .map(|(k, x)| (k.to_string(), x))
        .collect();
        v.extend(self.metrics.iter().cloned());
        v
    }
}

/// What the student produced for the envs' current step, `[N, …]`; each
/// segment writes its own rows.
struct Acted {
    nobs: Vec<f32>,
    actions: Vec<f32>,
    mu: Vec<f32>,
    sigma: Vec<f32>,
    values: Vec<f32>,
    log_probs: Vec<f32>,
}

impl Acted {
    fn new(n: usize, d: usize, a: usize) -> Acted {
        Acted {
            nobs: vec![0.0; n * d],
            actions: vec![0.0; n * a],
            mu: vec![0.0; n * a],
            sigma: vec![0.0; n * a],
            values: vec![0.0; n],
            log_probs: vec![0.0; n],
        }
    }
}

/// What envs wrote with [`Curricula::save_episodes`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedEpisodes {
    /// The files, named relative to the checkpoint's folder.
    pub files: Vec<FileRef>,
    /// What else the envs need to find their files again (which sim actor
    /// wrote which, say); the runner does not read it.
    #[serde(default)]
    pub index: serde_json::Value,
}

/// A checkpoint's episodes in progress: the envs' files and the runner's
/// own per-env sums (under `env_state.episodes`).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct EpisodesInProgress {
    saved: SavedEpisodes,
    returns: Vec<f64>,
    lengths: Vec<u64>,
}

/// Runner state that outlives iterations (checkpointed with the envs').
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct RunnerState {
    recent_returns: VecDeque<f64>,
    recent_lengths: VecDeque<f64>,
}

/// The training loop over one [`VecEnvironment`].
pub struct Runner<E: VecEnvironment + Curricula> {
    /// The envs.
    pub env: E,
    /// The student and its optimiser.
    pub learner: Ppo,
    parents: InProcessParents,
    storage: RolloutStorage,
    cfg: RunnerConfig,
    spec: EnvSpec,
    rng: ChaCha8Rng,
    iteration: u64,
    env_steps: u64,
    obs: Vec<f32>,
    groups: Vec<u32>,
    next_obs: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    episode_return: Vec<f64>,
    episode_length: Vec<u64>,
    state: RunnerState,
    /// The episode files of the last checkpoint written or resumed from:
    /// removed once a newer checkpoint has its own, since only the newest
    /// is resumed from in practice and each is megabytes.
    episode_files: Vec<PathBuf>,
    /// Size (bytes) and write time (s) of the last checkpoint's episodes.
    last_episodes_saved: Option<(u64, f64)>,
}

impl<E: VecEnvironment + Curricula> Runner<E> {
    /// A runner at iteration 0. Checks that the policy and every parent fit
    /// the envs' spec.
    pub fn new(
        mut env: E,
        learner: Ppo,
        experts: Vec<Expert>,
        cfg: RunnerConfig,
    ) -> Result<Runner<E>, LearnError> {
        let spec = env.spec();
        let (n, d, a) = (env.num_envs(), spec.obs_dim, spec.action_dim);
        let p = &learner.policy;
        if p.obs_dim() != d || p.action_dim() != a {
            return Err(LearnError::Shape(format!(
                "policy is {}→{} but the envs are {d}→{a}",
                p.obs_dim(),
                p.action_dim()
            )));
        }
        for (i, e) in experts.iter().enumerate() {
            if e.policy.obs_dim() != d || e.policy.action_dim() != a {
                return Err(LearnError::Shape(format!(
                    "expert {i} is {}→{} but the envs are {d}→{a}",
                    e.policy.obs_dim(),
                    e.policy.action_dim()
                )));
            }
        }
        let steps = learner.cfg.steps_per_env;
        let mut obs = vec![0.0; n * d];
        env.observe(&mut obs)?;
        let mut groups = vec![0; n];
        env.groups(&mut groups);
        Ok(Runner {
            storage: RolloutStorage::new(steps, n, d, a),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            env,
            learner,
            parents: InProcessParents { experts },
            cfg,
            spec,
            iteration: 0,
            env_steps: 0,
            next_obs: vec![0.0; n * d],
            obs,
            groups,
            reward: vec![0.0; n],
            terminated: vec![0; n],
            truncated: vec![0; n],
            episode_return: vec![0.0; n],
            episode_length: vec![0; n],
            state: RunnerState::default(),
            episode_files: Vec::new(),
            last_episodes_saved: None,
        })
    }

    /// Continues from a training checkpoint's state (the learner must
    /// already hold its weights and optimiser, see
    /// [`checkpoint::restore_training`]); `dir` is the checkpoint's folder.
    /// Where the checkpoint saved its envs' episodes they go on from where
    /// they were; where it did not (older checkpoints, envs that cannot,
    /// or files removed by a newer checkpoint) every env starts a fresh
    /// episode, as the checkpoint's writer did.
    pub fn resume(
        &mut self,
        train: &TrainState,
        dir: &Path,
        iteration: u64,
        env_steps: u64,
    ) -> Result<(), LearnError> {
        self.rng = train
            .rng
            .restore()
            .map_err(|e| LearnError::TrainState(format!("train.rng: {e}")))?;
        let env_state = train.env_state.get("env").cloned().unwrap_or_default();
        self.env.load_state(&env_state)?;
        if let Some(s) = train.env_state.get("runner") {
            self.state = serde_json::from_value(s.clone())
                .map_err(|e| LearnError::TrainState(format!("runner state: {e}")))?;
        }
        self.iteration = iteration;
        self.env_steps = env_steps;
        let episodes = match train.env_state.get("episodes") {
            None | Some(serde_json::Value::Null) => None,
            Some(v) => Some(
                serde_json::from_value::<EpisodesInProgress>(v.clone())
                    .map_err(|e| LearnError::TrainState(format!("episodes: {e}")))?,
            ),
        };
        let Some(episodes) = episodes else {
            return self.restart_envs();
        };
        let saved_envs = episodes.returns.len();
        if episodes.lengths.len() != saved_envs {
            return Err(LearnError::TrainState(format!(
                "episodes: returns for {saved_envs} envs, lengths for {}",
                episodes.lengths.len()
            )));
        }
        let missing: Vec<&str> = episodes
            .saved
            .files
            .iter()
            .filter(|f| !dir.join(&f.file).exists())
            .map(|f| f.file.as_str())
            .collect();
        if !missing.is_empty() {
            // A newer checkpoint removed them (see `episode_files`).
            eprintln!(
                "warning: {} in {} is gone (each checkpoint removes the one before's); every env starts a fresh episode",
                missing.join(", "),
                dir.display()
            );
            return self.restart_envs();
        }
        let origin = self.env.load_episodes(dir, &episodes.saved)?;
        let n = self.env.num_envs();
        if origin.len() != n {
            return Err(LearnError::TrainState(format!(
                "episodes: the envs placed {} of their {n} envs",
                origin.len()
            )));
        }
        if let Some(i) = origin.iter().flatten().find(|&&i| i >= saved_envs) {
            return Err(LearnError::TrainState(format!(
                "episodes: env {i} of the save, which holds {saved_envs}"
            )));
        }
        self.episode_files = episodes
            .saved
            .files
            .iter()
            .map(|f| dir.join(&f.file))
            .collect();
        self.episode_return = origin
            .iter()
            .map(|o| o.map_or(0.0, |i| episodes.returns[i]))
            .collect();
        self.episode_length = origin
            .iter()
            .map(|o| o.map_or(0, |i| episodes.lengths[i]))
            .collect();
        self.env.observe(&mut self.obs)?;
        self.env.groups(&mut self.groups);
        Ok(())
    }

    fn restart_envs(&mut self) -> Result<(), LearnError> {
        self.env.restart(self.iteration)?;
        self.env.observe(&mut self.obs)?;
        self.env.groups(&mut self.groups);
        self.episode_return.fill(0.0);
        self.episode_length.fill(0);
        Ok(())
    }

    /// Iterations completed.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// Env steps consumed.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Samples per iteration (`T·N`).
    pub fn batch_size(&self) -> usize {
        self.storage.len()
    }

    /// The envs' spec.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Resizes the per-env buffers after a membership change: `origin[i]`
    /// is the old row of new row `i`.
    fn reshape(&mut self, origin: &[Option<usize>]) -> Result<(), LearnError> {
        let (n, d, a) = (origin.len(), self.spec.obs_dim, self.spec.action_dim);
        let pick = |old: &[f64]| -> Vec<f64> {
            origin.iter().map(|o| o.map_or(0.0, |i| old[i])).collect()
        };
        self.episode_return = pick(&self.episode_return);
        let lengths: Vec<f64> = self.episode_length.iter().map(|&l| l as f64).collect();
        self.episode_length = pick(&lengths).into_iter().map(|l| l as u64).collect();
        self.obs = vec![0.0; n * d];
        self.next_obs = vec![0.0; n * d];
        self.groups = vec![0; n];
        self.reward = vec![0.0; n];
        self.terminated = vec![0; n];
        self.truncated = vec![0; n];
        self.storage = RolloutStorage::new(self.learner.cfg.steps_per_env, n, d, a);
        self.env.observe(&mut self.obs)?;
        self.env.groups(&mut self.groups);
        Ok(())
    }

    /// Collects one rollout, relabels it and updates the student.
    pub fn iterate(&mut self) -> Result<IterationReport, LearnError> {
        let t0 = Instant::now();
        if let Some(origin) = self.env.begin_iteration()? {
            self.reshape(&origin)?;
        }
        let (n, d, a) = (self.env.num_envs(), self.spec.obs_dim, self.spec.action_dim);
        if n == 0 {
            return Err(LearnError::Env("no envs are attached".into()));
        }
        let gamma = self.learner.cfg.gamma;
        let steps = self.storage.steps;
        let segments = self.env.segments();
        let mut acted = Acted::new(n, d, a);
        let mut reward_sum = 0.0f64;
        let mut done_steps = vec![0usize; segments.len()];
        let mut lost = vec![false; segments.len()];
        let mut pending = segments.len();
        self.storage.clear();
        for (k, rows) in segments.iter().enumerate() {
            self.act_and_submit(k, rows.clone(), &mut acted)?;
        }
        while pending > 0 {
            let out = EnvStepBuffers {
                obs: &mut self.next_obs,
                reward: &mut self.reward,
                terminated: &mut self.terminated,
                truncated: &mut self.truncated,
            };
            let k = match self.env.wait_step(&acted.actions, out)? {
                SegmentStep::Stepped(k) => k,
                SegmentStep::Lost(k) => {
                    if !lost[k] && done_steps[k] < steps {
                        pending -= 1;
                    }
                    lost[k] = true;
                    continue;
                }
            };
            if lost[k] || done_steps[k] >= steps {
                return Err(LearnError::Env(format!(
                    "segment {k} stepped when it had no actions"
                )));
            }
            let r = segments[k].clone();
            let (rd, ra) = (r.start * d..r.end * d, r.start * a..r.end * a);
            self.storage.push_rows(
                done_steps[k],
                r.start,
                &StepRecord {
                    obs: &acted.nobs[rd.clone()],
                    raw_obs: &self.obs[rd.clone()],
                    actions: &acted.actions[ra.clone()],
                    rewards: &self.reward[r.clone()],
                    terminated: &self.terminated[r.clone()],
                    truncated: &self.truncated[r.clone()],
                    values: &acted.values[r.clone()],
                    log_probs: &acted.log_probs[r.clone()],
                    mu: &acted.mu[ra.clone()],
                    sigma: &acted.sigma[ra],
                    groups: &self.groups[r.clone()],
                },
                gamma,
            );
            for i in r.clone() {
                let x = self.reward[i] as f64;
                reward_sum += x;
                self.episode_return[i] += x;
                self.episode_length[i] += 1;
                if self.terminated[i] != 0 || self.truncated[i] != 0 {
                    push_recent(&mut self.state.recent_returns, self.episode_return[i]);
                    push_recent(
                        &mut self.state.recent_lengths,
                        self.episode_length[i] as f64,
                    );
                    self.episode_return[i] = 0.0;
                    self.episode_length[i] = 0;
                }
            }
            self.obs[rd.clone()].copy_from_slice(&self.next_obs[rd]);
            self.env.groups(&mut self.groups);
            done_steps[k] += 1;
            if done_steps[k] < steps {
                self.act_and_submit(k, r, &mut acted)?;
            } else {
                pending -= 1;
            }
        }
        self.storage.mark_filled();
        let mut last_values = vec![0.0f32; n];
        let dev = self.learner.policy.device();
        tch::no_grad(|| {
            let p = &self.learner.policy;
            let raw = Tensor::from_slice(&self.obs)
                .view([n as i64, d as i64])
                .to_device(dev);
            to_vec(&p.value(&p.normalize(&raw)), &mut last_values);
        });
        let lam = self.learner.cfg.lam;
        self.storage.compute_returns(&last_values, gamma, lam);
        match self.env.labeller() {
            Some(experts) => experts.label(&mut self.storage)?,
            None => self.parents.label(&mut self.storage)?,
        }
        if lost.iter().any(|&l| l) {
            let mut keep = vec![true; n];
            for (k, rows) in segments.iter().enumerate() {
                if lost[k] {
                    keep[rows.clone()].fill(false);
                }
            }
            self.storage = self.storage.retain_envs(&keep);
        }
        let collect_s = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let w = self.cfg.schedule.weight(self.iteration);
        let samples = self.storage.len();
        if samples == 0 {
            return Err(LearnError::Env(
                "every sim actor of this iteration was lost".into(),
            ));
        }
        let update = self.learner.update(&self.storage, w, &mut self.rng);
        let update_s = t1.elapsed().as_secs_f64();
        self.iteration += 1;
        self.env_steps += samples as u64;
        let trained_envs = self.storage.envs;
        if trained_envs != n {
            // Back to the full layout; `begin_iteration` reshapes next time.
            self.storage = RolloutStorage::new(steps, n, d, a);
        }
        let mean = |q: &VecDeque<f64>| {
            if q.is_empty() {
                f64::NAN
            } else {
                q.iter().sum::<f64>() / q.len() as f64
            }
        };
        Ok(IterationReport {
            iteration: self.iteration,
            env_steps: self.env_steps,
            samples,
            envs: trained_envs,
            update,
            mean_reward: reward_sum / samples as f64,
            mean_return: mean(&self.state.recent_returns),
            mean_episode_length: mean(&self.state.recent_lengths),
            collect_s,
            update_s,
            metrics: self.env.metrics(),
            score: self.env.score(),
        })
    }

    /// Runs the student on the rows `rows` of the current observations:
    /// updates the normaliser, samples actions with the runner's noise
    /// stream, writes actions, μ, σ, values, log-probabilities and the
    /// normalised observations into those rows of `out`, and hands the
    /// actions of segment `segment` to the envs.
    fn act_and_submit(
        &mut self,
        segment: usize,
        rows: Range<usize>,
        out: &mut Acted,
    ) -> Result<(), LearnError> {
        let (d, a) = (self.spec.obs_dim, self.spec.action_dim);
        let k = rows.len();
        let dev = self.learner.policy.device();
        let raw = Tensor::from_slice(&self.obs[rows.start * d..rows.end * d])
            .view([k as i64, d as i64])
            .to_device(dev);
        self.learner.policy.update_normalizer(&raw);
        let mut noise = vec![0.0f32; k * a];
        for z in noise.iter_mut() {
            *z = StandardNormal.sample(&mut self.rng);
        }
        let (ra, rv) = (rows.start * a..rows.end * a, rows.clone());
        tch::no_grad(|| {
            let p = &self.learner.policy;
            let x = p.normalize(&raw);
            let dist = p.dist(&x);
            let eps = Tensor::from_slice(&noise)
                .view([k as i64, a as i64])
                .to_device(dev);
            let act = &dist.mean + &dist.std * eps;
            to_vec(&dist.log_prob(&act), &mut out.log_probs[rv.clone()]);
            to_vec(&p.value(&x), &mut out.values[rv]);
            to_vec(&act, &mut out.actions[ra.clone()]);
            to_vec(&dist.mean, &mut out.mu[ra.clone()]);
            to_vec(&dist.std, &mut out.sigma[ra]);
            to_vec(&x, &mut out.nobs[rows.start * d..rows.end * d]);
        });
        self.env.submit(segment, &out.actions)
    }

    /// Writes a training checkpoint `ckpt_<iteration>` into `dir` with the
    /// envs' episodes in progress ([`Curricula::save_episodes`]); envs
    /// that cannot save them are restarted instead ([`Curricula::restart`]).
    pub fn checkpoint(&mut self, dir: &Path, elapsed_s: f64) -> Result<PathBuf, LearnError> {
        let stem = format!("ckpt_{:06}", self.iteration);
        std::fs::create_dir_all(dir).map_err(|e| LearnError::io(dir, e))?;
        let t0 = Instant::now();
        let saved = self.env.save_episodes(dir, &stem)?;
        self.last_episodes_saved = saved.as_ref().map(|s| {
            let bytes = s.files.iter().map(|f| f.bytes).sum();
            (bytes, t0.elapsed().as_secs_f64())
        });
        let new_files: Vec<PathBuf> = saved
            .iter()
            .flat_map(|s| &s.files)
            .map(|f| dir.join(&f.file))
            .collect();
        let episodes = saved.map(|saved| EpisodesInProgress {
            saved,
            returns: self.episode_return.clone(),
            lengths: self.episode_length.clone(),
        });
        let env_state = serde_json::json!({
            "env": self.env.state(),
            "runner": serde_json::to_value(&self.state).expect("runner state serialises"),
            "episodes": episodes.as_ref().map(|e| serde_json::to_value(e).expect("sums serialise")),
        });
        let path = checkpoint::save(
            &self.learner,
            SaveRequest {
                dir,
                stem: &stem,
                spec: &self.spec,
                provenance: Provenance {
                    run: self.cfg.run.clone(),
                    parents: self
                        .parents
                        .experts
                        .iter()
                        .map(|e| e.weights_sha256.clone())
                        .chain(self.cfg.external_parents.iter().cloned())
                        .collect(),
                    schedule: self.cfg.schedule,
                    iteration: self.iteration,
                    env_steps: self.env_steps,
                    seed: self.cfg.seed,
                    code_revision: self.cfg.code_revision.clone(),
                    created_unix: std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map(|d| d.as_secs())
                        .unwrap_or(0),
                },
                rng: &self.rng,
                env_state,
                elapsed_s,
            },
        )?;
        if episodes.is_none() {
            self.restart_envs()?;
        }
        // The manifest that names the new files is down: the last
        // checkpoint's episode files are no longer the newest.
        for old in std::mem::replace(&mut self.episode_files, new_files) {
            if !self.episode_files.contains(&old) {
                let _ = std::fs::remove_file(old);
            }
        }
        Ok(path)
    }

    /// Size (bytes) and write time (s) of the episodes the last checkpoint
    /// saved (`None`: it saved none, or none was written yet).
    pub fn last_episodes_saved(&self) -> Option<(u64, f64)> {
        self.last_episodes_saved
    }
}

/// Keeps the last episodes' figures, as many as `metrics.csv`'s
/// `episode/ended/<cause>` window covers, so the columns describe the same
/// episodes.
fn push_recent(q: &mut VecDeque<f64>, x: f64) {
    if q.len() == RecentEnds::WINDOW {
        q.pop_front();
    }
    q.push_back(x);
}
