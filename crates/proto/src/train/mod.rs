//! The training-job schema: policy architecture, PPO hyper-parameters, the
//! BC/RL blend schedule, the budget and the parents (experts) with their
//! terrain routing. One TOML file (`configs/jobs/*.toml`) holds a whole job:
//! its `[env]` table is an [`EnvConfig`]. One file a section (`policy`,
//! `ppo`, `schedule`, `parents`, `graph`, re-exported here); the budget
//! and the job itself here.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::config::EnvConfig;
use crate::error::{
    check_range, parse_toml, read_config_text, resolve_beside, ConfigError, FieldError,
};

mod graph;
mod parents;
mod policy;
mod ppo;
mod schedule;

pub use graph::{GraphConfig, SimActorPlan, SimGroupConfig};
pub use parents::{CheckpointRef, ExpertConfig};
pub use policy::{Activation, PolicyConfig, StdParam};
pub use ppo::{LrSchedule, PpoConfig};
pub use schedule::BlendSchedule;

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
    /// checkpoints, its `base` file) are taken from the file's folder.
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

    /// Parses and validates TOML; `origin` names it in errors, and a
    /// `base` file it names is taken from `origin`'s folder
    /// ([`crate::base`]).
    pub fn from_toml_str(text: &str, origin: impl AsRef<Path>) -> Result<TrainConfig, ConfigError> {
        let origin = origin.as_ref();
        let cfg: TrainConfig = match crate::base::merged_with_bases(text, origin)? {
            Some(merged) => {
                toml::Value::Table(merged)
                    .try_into()
                    .map_err(|e: toml::de::Error| ConfigError::Parse {
                        file: origin.to_path_buf(),
                        message: format!("{} (with its base files laid under it)", e.message()),
                    })?
            }
            None => parse_toml(text, origin)?,
        };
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
    fn every_shipped_job_loads_and_its_base_gives_the_tuned_recipe() {
        let jobs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/jobs");
        let mut with_base = 0;
        for entry in std::fs::read_dir(&jobs).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            let cfg = TrainConfig::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
            let text = std::fs::read_to_string(&path).unwrap();
            if text.contains("base = \"../recipes/pup-ppo.toml\"") {
                with_base += 1;
                let at = path.display();
                assert_eq!(cfg.ppo.lr_schedule, LrSchedule::Fixed, "{at}");
                assert_eq!(cfg.ppo.learning_rate, 1e-4, "{at}");
                assert_eq!(cfg.ppo.steps_per_env, 24, "{at}");
                assert!(!cfg.policy.normalize_obs, "{at}");
                assert_eq!(cfg.policy.actor_hidden, vec![256, 128, 64], "{at}");
                // What the job itself says stays its own.
                assert!(!cfg.env.terrains.is_empty(), "{at}");
            }
        }
        assert!(with_base >= 8, "{with_base} shipped jobs name the recipe");
    }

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
