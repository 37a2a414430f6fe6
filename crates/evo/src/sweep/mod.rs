//! `pedigree sweep`: PG-1's experiment. For each family (two parents, given
//! as checkpoints or trained first as specialists on their niches) it
//! trains children on the union of the parents' terrains — every terrain
//! relabelled by the parent whose niche it is — under many BC→RL
//! transitions and the baselines (pure BC, pure RL from scratch and from a
//! parent), each for the same env-step budget and over several seeds, then
//! scores them on each terrain. The runs go through the evolution's manager
//! and workers (a [`SweepPolicy`] in place of the evolution's), so a sweep
//! spreads over hosts, survives killed workers and resumes with the runs
//! that are missing.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use pedigree_proto::error::FieldError;
use pedigree_proto::{BlendSchedule, BudgetConfig, TerrainGenome, TrainConfig};
use serde::{Deserialize, Serialize};

use crate::config::{
    bad, beside, parse_checked, resolve_run_paths, ClusterConfig, ControlConfig, EvaluationConfig,
    EvolveConfig, JobsConfig, LimitsConfig, PolicyChoices, PoolConfig, TrainKindConfig,
};
use crate::run::{Import, RunDefinition};

mod policy;

pub use policy::{Named, SweepPolicy};

/// One parent of a family.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParentConfig {
    /// Its niche: the terrains it is a specialist of (and relabels).
    pub terrains: Vec<TerrainGenome>,
    /// A trained checkpoint (manifest or `latest.json`); without one the
    /// sweep trains a pure-RL specialist on the niche first.
    #[serde(default)]
    pub checkpoint: Option<PathBuf>,
}

/// Two parents whose children the sweep trains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FamilyConfig {
    /// Its name (run names start with it).
    pub name: String,
    /// Exactly two.
    pub parents: Vec<ParentConfig>,
}

/// `exp` schedules whose transition points are log-spaced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpSpread {
    /// How many.
    pub count: usize,
    /// First transition point (iteration where `w_i` first drops below ½).
    pub first: u64,
    /// Last transition point.
    pub last: u64,
}

/// The BC→RL transitions to try.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransitionsConfig {
    /// `w_i = λ^i` with λ chosen so the transition points are log-spaced
    /// between `first` and `last`.
    pub exp: Option<ExpSpread>,
    /// `step` schedules: BC until iteration k, then RL.
    pub step: Vec<u64>,
    /// `linear` schedules: w falls from 1 to 0 over k iterations.
    pub linear: Vec<u64>,
    /// Any further schedules, as in a job file's `[schedule]`.
    pub schedules: Vec<BlendSchedule>,
}

/// The baselines every family gets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaselinesConfig {
    /// Pure BC: `w_i = 1` throughout.
    pub pure_bc: bool,
    /// Pure RL from a random initialisation (`w_i = 0`; the parents still
    /// label, so its BC loss is measured).
    pub pure_rl: bool,
    /// Pure RL starting from these parents' weights (indices into
    /// `parents`).
    pub pure_rl_from: Vec<usize>,
}

impl Default for BaselinesConfig {
    fn default() -> Self {
        BaselinesConfig {
            pure_bc: true,
            pure_rl: true,
            pure_rl_from: vec![0],
        }
    }
}

/// Every child's budget: the same env steps for all.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChildBudget {
    /// Env steps over all envs.
    pub env_steps: u64,
}

/// How the report reads the results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReportConfig {
    /// A transition at or before this iteration hands over "early" (the
    /// paper's ~200 of 1,500 iterations): the summary's early and late
    /// means beside the slope that judges claim (2).
    pub early_transition: u64,
    /// A parent whose d\* on each of its niche terrains reaches this (m)
    /// mastered its niche; a child's win over a parent that did not is
    /// reported as "parents unfinished", not as PG-1's effect. Not
    /// written at its default, so sweeps stored before it resume.
    #[serde(skip_serializing_if = "is_default_master")]
    pub master_threshold: f64,
}

/// The evolution's quickstart threshold: d\* ≥ 4 m.
const DEFAULT_MASTER_THRESHOLD: f64 = 4.0;

fn is_default_master(t: &f64) -> bool {
    *t == DEFAULT_MASTER_THRESHOLD
}

impl Default for ReportConfig {
    fn default() -> Self {
        ReportConfig {
            early_transition: 200,
            master_threshold: DEFAULT_MASTER_THRESHOLD,
        }
    }
}

/// A whole sweep (`configs/sweeps/*.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    /// Run name: `runs/<name>/`.
    pub name: String,
    /// Base of the parents' seeds.
    #[serde(default)]
    pub seed: u64,
    /// Local workers `pedigree sweep` starts.
    #[serde(default = "default_workers")]
    pub workers: usize,
    /// Every child is trained once per seed.
    #[serde(default = "default_seeds")]
    pub seeds: Vec<u64>,
    /// The families.
    pub families: Vec<FamilyConfig>,
    /// The BC→RL transitions.
    #[serde(default)]
    pub transitions: TransitionsConfig,
    /// The baselines.
    #[serde(default)]
    pub baselines: BaselinesConfig,
    /// Every child's budget.
    pub budget: ChildBudget,
    /// Budget of the parents the sweep trains itself.
    #[serde(default)]
    pub specialist: BudgetConfig,
    /// How every species is scored (protocol, rungs, episodes).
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
    /// The report's reading of the results.
    #[serde(default)]
    pub report: ReportConfig,
    /// The training-job template (as the evolution's `[job]`).
    #[serde(default)]
    pub job: TrainConfig,
}

fn default_workers() -> usize {
    2
}

fn default_seeds() -> Vec<u64> {
    vec![1]
}

/// What kind of child a run is (the report's colours).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// A BC→RL transition.
    Transition,
    /// Pure BC.
    PureBc,
    /// Pure RL from scratch.
    PureRl,
    /// Pure RL from parent `i`'s weights.
    PureRlFrom(usize),
}

/// One child of the sweep, before seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct Arm {
    /// Short label: `exp-t40`, `step-100`, `bc`, `rl`, `rl-p0`.
    pub label: String,
    /// Its kind.
    pub variant: Variant,
    /// Its schedule.
    pub schedule: BlendSchedule,
}

/// One planned training run of the sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepRun {
    /// Run (job) name: `<family>.<arm>.s<seed>`.
    pub name: String,
    /// Family index.
    pub family: usize,
    /// The arm.
    pub arm: Arm,
    /// The seed of this arm's run (its env and learner seeds).
    pub seed: u64,
}

/// A distinct parent (families may share one).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepParent {
    /// Run (job) name: `parent.<niche>`.
    pub name: String,
    /// The config.
    pub config: ParentConfig,
    /// Seed of its training.
    pub seed: u64,
}

/// A terrain as a name part: `rough-0.50`.
fn genome_name(g: &TerrainGenome) -> String {
    let mut s = format!("{}-{:.2}", g.kind.name(), g.difficulty);
    if g.seed != 0 {
        s += &format!("-{}", g.seed);
    }
    s
}

fn fmt_weight(w: f64) -> String {
    let s = format!("{w:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The label of a schedule as an arm.
pub fn schedule_label(s: &BlendSchedule) -> String {
    match *s {
        BlendSchedule::Exp { .. } => match s.transition() {
            Some(t) => format!("exp-t{t}"),
            None => "exp-l1".into(),
        },
        BlendSchedule::Step { k } => format!("step-{k}"),
        BlendSchedule::Linear { k } => format!("linear-{k}"),
        BlendSchedule::Constant { weight } => format!("const-{}", fmt_weight(weight)),
    }
}

/// Log-spaced integer transition points from `first` to `last`, distinct.
pub fn log_spaced(spread: &ExpSpread) -> Vec<u64> {
    let (a, b) = (spread.first.max(1) as f64, spread.last.max(1) as f64);
    let n = spread.count;
    let mut out: Vec<u64> = (0..n)
        .map(|i| {
            let f = if n == 1 {
                0.0
            } else {
                i as f64 / (n - 1) as f64
            };
            (a * (b / a).powf(f)).round() as u64
        })
        .collect();
    out.dedup();
    out
}

impl SweepConfig {
    /// Reads and validates a sweep file; relative checkpoint, URDF and
    /// zenoh-config paths are taken from its folder.
    pub fn from_file(path: &Path) -> Result<SweepConfig> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let mut cfg = Self::from_toml_str(&text, path)?;
        for f in &mut cfg.families {
            for p in &mut f.parents {
                if let Some(c) = &mut p.checkpoint {
                    beside(path, c);
                }
            }
        }
        resolve_run_paths(path, &mut cfg.control, &mut cfg.job);
        Ok(cfg)
    }

    /// Parses and validates TOML; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<SweepConfig> {
        parse_checked(text, origin, SweepConfig::validate)
    }

    /// Checks the sweep's own fields; the evolution config it makes checks
    /// the rest (job template, leases, evaluation).
    pub fn validate(&self) -> Result<(), FieldError> {
        pedigree_proto::Name::new(self.name.as_str()).map_err(|e| bad("name", e.to_string()))?;
        if self.families.is_empty() {
            return Err(bad("families", "at least one family is needed"));
        }
        for (i, f) in self.families.iter().enumerate() {
            let field = format!("families[{i}]");
            // Run names are `<family>.<arm>.s<seed>`: a dot in the family
            // would make them ambiguous.
            pedigree_proto::Name::new(f.name.as_str())
                .map_err(|e| bad(format!("{field}.name"), e.to_string()))?;
            if f.name.contains('.') {
                return Err(bad(
                    format!("{field}.name"),
                    format!(
                        "`{}` holds a `.`, which separates a family from its arm in run names",
                        f.name
                    ),
                ));
            }
            if self.families[..i].iter().any(|g| g.name == f.name) {
                return Err(bad(
                    format!("{field}.name"),
                    format!("`{}` is used twice", f.name),
                ));
            }
            if f.parents.len() != 2 {
                return Err(bad(
                    format!("{field}.parents"),
                    format!("a family has exactly two parents, not {}", f.parents.len()),
                ));
            }
            for (k, p) in f.parents.iter().enumerate() {
                if p.terrains.is_empty() {
                    return Err(bad(
                        format!("{field}.parents[{k}].terrains"),
                        "a parent needs its niche terrains",
                    ));
                }
                for (j, t) in p.terrains.iter().enumerate() {
                    t.validate(&format!("{field}.parents[{k}].terrains[{j}]"))?;
                }
            }
            let (a, b) = (&f.parents[0].terrains, &f.parents[1].terrains);
            if let Some(t) = a.iter().find(|t| b.contains(t)) {
                return Err(bad(format!("{field}.parents"), format!("terrain {t} is in both parents' niches; each terrain is relabelled by one parent")));
            }
            for &p in &self.baselines.pure_rl_from {
                if p >= 2 {
                    return Err(bad(
                        "baselines.pure_rl_from",
                        format!("parent index {p}, but a family has parents 0 and 1"),
                    ));
                }
            }
        }
        if self.seeds.is_empty() {
            return Err(bad("seeds", "at least one seed"));
        }
        for (i, s) in self.seeds.iter().enumerate() {
            if self.seeds[..i].contains(s) {
                return Err(bad("seeds", format!("{s} is listed twice")));
            }
        }
        if let Some(e) = &self.transitions.exp {
            if e.count == 0 || e.first == 0 || e.first > e.last {
                return Err(bad(
                    "transitions.exp",
                    format!(
                        "need count ≥ 1 and 1 ≤ first ≤ last (got count {}, first {}, last {})",
                        e.count, e.first, e.last
                    ),
                ));
            }
        }
        for (i, s) in self.transitions.schedules.iter().enumerate() {
            if let BlendSchedule::Exp { lambda } | BlendSchedule::Constant { weight: lambda } = *s {
                if !(0.0..=1.0).contains(&lambda) {
                    return Err(bad(
                        format!("transitions.schedules[{i}]"),
                        format!("{lambda} is not in [0, 1]"),
                    ));
                }
            }
        }
        if self.arms().iter().all(|a| a.variant != Variant::Transition) {
            return Err(bad(
                "transitions",
                "no BC→RL transition is configured (exp, step, linear or schedules)",
            ));
        }
        if self.budget.env_steps == 0 {
            return Err(bad("budget.env_steps", "must be positive"));
        }
        let m = self.report.master_threshold;
        if !(m.is_finite() && m > 0.0) {
            return Err(bad(
                "report.master_threshold",
                format!("{m} m is not a positive distance"),
            ));
        }
        // The shortest child (the family with the most terrains) sets the bar.
        let iterations = (0..self.families.len())
            .map(|f| self.child_budget(self.family_terrains(f).len()).iterations)
            .min()
            .unwrap_or(0);
        let late: Vec<String> = self
            .arms()
            .iter()
            .filter(|a| {
                a.variant == Variant::Transition
                    && a.schedule.transition().is_some_and(|t| t >= iterations)
            })
            .map(|a| a.label.clone())
            .collect();
        if !late.is_empty() {
            return Err(bad("transitions", format!("{} hand over at or after the budget's last iteration ({iterations} with budget.env_steps = {}): they would be pure BC", late.join(", "),
                self.budget.env_steps)));
        }
        // Each names a species' job, folder and services: a long family
        // name or a parent of many terrains could make one too long.
        let names = self.parents().into_iter().map(|p| p.name);
        for name in names.chain(self.runs().into_iter().map(|r| r.name)) {
            pedigree_proto::Name::new(name)
                .map_err(|e| bad("families", format!("a run name made of them: {e}")))?;
        }
        Ok(())
    }

    /// The arms of every family: the transitions, then the baselines;
    /// duplicates (by label) are dropped.
    pub fn arms(&self) -> Vec<Arm> {
        let mut out: Vec<Arm> = Vec::new();
        let mut push = |label: String, variant: Variant, schedule: BlendSchedule| {
            if !out.iter().any(|a| a.label == label) {
                out.push(Arm {
                    label,
                    variant,
                    schedule,
                });
            }
        };
        let t = &self.transitions;
        let mut schedules: Vec<BlendSchedule> = Vec::new();
        if let Some(e) = &t.exp {
            schedules.extend(
                log_spaced(e)
                    .into_iter()
                    .map(BlendSchedule::exp_with_transition),
            );
        }
        schedules.extend(t.step.iter().map(|&k| BlendSchedule::Step { k }));
        schedules.extend(t.linear.iter().map(|&k| BlendSchedule::Linear { k }));
        schedules.extend(t.schedules.iter().copied());
        for s in schedules {
            push(schedule_label(&s), Variant::Transition, s);
        }
        let b = &self.baselines;
        if b.pure_bc {
            push(
                "bc".into(),
                Variant::PureBc,
                BlendSchedule::Constant { weight: 1.0 },
            );
        }
        if b.pure_rl {
            push(
                "rl".into(),
                Variant::PureRl,
                BlendSchedule::Constant { weight: 0.0 },
            );
        }
        for &p in &b.pure_rl_from {
            push(
                format!("rl-p{p}"),
                Variant::PureRlFrom(p),
                BlendSchedule::Constant { weight: 0.0 },
            );
        }
        out
    }

    /// The distinct parents, in order of first appearance.
    pub fn parents(&self) -> Vec<SweepParent> {
        let mut out: Vec<SweepParent> = Vec::new();
        for f in &self.families {
            for p in &f.parents {
                if out.iter().any(|q| q.config == *p) {
                    continue;
                }
                let niche: Vec<String> = p.terrains.iter().map(genome_name).collect();
                let mut name = format!("parent.{}", niche.join("_"));
                if out.iter().any(|q| q.name == name) {
                    name = format!("{name}.{}", out.len());
                }
                out.push(SweepParent {
                    name,
                    config: p.clone(),
                    seed: self.seed.wrapping_add(out.len() as u64 + 1),
                });
            }
        }
        out
    }

    /// The parent of family `f` at index `k`, as an index into [`Self::parents`].
    pub fn parent_of(&self, f: usize, k: usize) -> usize {
        let want = &self.families[f].parents[k];
        self.parents()
            .iter()
            .position(|p| p.config == *want)
            .expect("every family parent is listed")
    }

    /// Every child run, seed-major (a sweep stopped half-way has every arm
    /// for the first seeds rather than every seed for the first arms).
    pub fn runs(&self) -> Vec<SweepRun> {
        let arms = self.arms();
        let mut out = Vec::new();
        for &seed in &self.seeds {
            for (f, fam) in self.families.iter().enumerate() {
                for arm in &arms {
                    out.push(SweepRun {
                        name: format!("{}.{}.s{seed}", fam.name, arm.label),
                        family: f,
                        arm: arm.clone(),
                        seed,
                    });
                }
            }
        }
        out
    }

    /// The union of family `f`'s niches, parent 0's first.
    pub fn family_terrains(&self, f: usize) -> Vec<TerrainGenome> {
        let mut out: Vec<TerrainGenome> = Vec::new();
        for p in &self.families[f].parents {
            for t in &p.terrains {
                if !out.contains(t) {
                    out.push(*t);
                }
            }
        }
        out
    }

    /// Env steps per iteration of a child on `terrains` terrains.
    pub(crate) fn batch(&self, terrains: usize) -> u64 {
        (terrains * self.jobs.sims_per_terrain * self.jobs.envs_per_sim) as u64
            * self.job.ppo.steps_per_env as u64
    }

    /// Every family's terrains, each once, in order of first appearance:
    /// the sweep's pool.
    pub fn all_terrains(&self) -> Vec<TerrainGenome> {
        let mut terrains: Vec<TerrainGenome> = Vec::new();
        for f in 0..self.families.len() {
            for t in self.family_terrains(f) {
                if !terrains.contains(&t) {
                    terrains.push(t);
                }
            }
        }
        terrains
    }

    /// A child's budget: `budget.env_steps`, as whole iterations.
    pub fn child_budget(&self, terrains: usize) -> BudgetConfig {
        let batch = self.batch(terrains).max(1);
        let iterations = self.budget.env_steps.div_ceil(batch).max(1);
        BudgetConfig {
            iterations,
            max_minutes: None,
            env_steps: Some(iterations * batch),
        }
    }

    /// The evolution config the manager runs the sweep with: the pool is
    /// every family's terrains, no mutation, room for every run.
    pub fn evolve_config(&self) -> Result<EvolveConfig> {
        let terrains = self.all_terrains();
        let species = self.parents().len() + self.runs().len();
        let cfg = EvolveConfig {
            name: self.name.clone(),
            seed: self.seed,
            workers: self.workers,
            pool: PoolConfig {
                max_active: terrains.len(),
                terrains,
                ..PoolConfig::default()
            },
            limits: LimitsConfig {
                max_generations: 1,
                max_species: species,
                max_mutations: 0,
                max_mutations_per_generation: None,
            },
            policy: PolicyChoices::default(),
            evaluation: self.evaluation.clone(),
            jobs: self.jobs.clone(),
            control: self.control.clone(),
            cluster: self.cluster.clone(),
            specialist: TrainKindConfig {
                schedule: BlendSchedule::Constant { weight: 0.0 },
                budget: self.specialist.clone(),
            },
            child: TrainKindConfig {
                schedule: BlendSchedule::Constant { weight: 0.0 },
                budget: self.child_budget(2),
            },
            job: self.job.clone(),
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// The text a resumed sweep must match (endpoints and worker count aside).
    pub fn comparable_text(&self) -> Result<String> {
        let mut c = self.clone();
        c.control = ControlConfig::default();
        c.cluster = ClusterConfig::default();
        c.jobs.learner_device = Default::default();
        c.workers = 0;
        Ok(toml::to_string(&c)?)
    }

    /// This sweep as a run of the manager: its evolution config, the
    /// [`SweepPolicy`] and the parents given as checkpoints.
    pub fn definition(&self) -> Result<RunDefinition> {
        let imports = self
            .parents()
            .into_iter()
            .filter_map(|p| {
                p.config.checkpoint.clone().map(|c| Import {
                    name: p.name.clone(),
                    checkpoint: c,
                    niche: p.config.terrains.clone(),
                })
            })
            .collect();
        Ok(RunDefinition {
            config: self.evolve_config()?,
            policy: Box::new(SweepPolicy::new(self.clone())),
            extra_config: Some(self.comparable_text()?),
            imports,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const QUICK: &str = r#"
name = "sw"
seeds = [1, 2]
[[families]]
name = "fr"
[[families.parents]]
terrains = [{ kind = "flat", difficulty = 0.0 }]
[[families.parents]]
terrains = [{ kind = "rough", difficulty = 0.5 }]
[transitions]
exp = { count = 4, first = 10, last = 1000 }
step = [50]
linear = [100]
[budget]
env_steps = 3_000_000
[specialist]
iterations = 10
"#;

    fn quick() -> SweepConfig {
        SweepConfig::from_toml_str(QUICK, Path::new("sweep.toml")).unwrap()
    }

    #[test]
    fn the_generator_gives_the_transition_points_it_claims() {
        let cfg = quick();
        let arms = cfg.arms();
        let labels: Vec<&str> = arms.iter().map(|a| a.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "exp-t10",
                "exp-t46",
                "exp-t215",
                "exp-t1000",
                "step-50",
                "linear-100",
                "bc",
                "rl",
                "rl-p0"
            ]
        );
        let want = [10, 46, 215, 1000, 50, 51];
        for (arm, t) in arms.iter().zip(want) {
            assert_eq!(arm.schedule.transition(), Some(t), "{}", arm.label);
            // And the weights agree, iteration by iteration.
            assert!(arm.schedule.weight(t - 1) >= 0.5 && arm.schedule.weight(t) < 0.5);
        }
        assert_eq!(arms[6].schedule.transition(), None);
        assert_eq!(arms[7].schedule.transition(), Some(0));
        // Log-spaced: equal ratios between neighbours, up to rounding.
        let ts = log_spaced(cfg.transitions.exp.as_ref().unwrap());
        for w in ts.windows(3) {
            let (r1, r2) = (w[1] as f64 / w[0] as f64, w[2] as f64 / w[1] as f64);
            assert!((r1 / r2 - 1.0).abs() < 0.05, "{ts:?}");
        }
    }

    #[test]
    fn every_child_gets_the_same_env_steps_and_runs_are_seed_major() {
        let cfg = quick();
        let b = cfg.child_budget(2);
        // 2 terrains × 1 sim × 32 envs × 24 steps = 1536 per iteration.
        assert_eq!(b.iterations, 3_000_000u64.div_ceil(1536));
        assert_eq!(b.env_steps, Some(b.iterations * 1536));
        let runs = cfg.runs();
        assert_eq!(runs.len(), 2 * 9);
        assert_eq!(runs[0].name, "fr.exp-t10.s1");
        assert_eq!(runs[9].name, "fr.exp-t10.s2");
        let parents = cfg.parents();
        assert_eq!(parents[0].name, "parent.flat-0.00");
        assert_eq!(parents[1].name, "parent.rough-0.50");
        let e = cfg.evolve_config().unwrap();
        assert_eq!(e.pool.terrains.len(), 2);
        assert_eq!(e.limits.max_species, 2 + 18);
    }

    #[test]
    fn bad_sweeps_name_the_field() {
        let err = |edit: &dyn Fn(&str) -> String| {
            SweepConfig::from_toml_str(&edit(QUICK), Path::new("s.toml"))
                .unwrap_err()
                .to_string()
        };
        let e = err(&|t| t.replace("env_steps = 3_000_000", "env_steps = 30_000"));
        assert!(
            e.contains("s.toml") && e.contains("field `transitions`:"),
            "{e}"
        );
        let e = err(&|t| t.replace("seeds = [1, 2]", "seeds = [1, 1]"));
        assert!(e.contains("field `seeds`:"), "{e}");
        let e = err(&|t| t.replace("\"rough\", difficulty = 0.5", "\"flat\", difficulty = 0.0"));
        assert!(e.contains("both parents"), "{e}");
        let e = err(&|t| t.replace("name = \"fr\"", "name = \"f r\""));
        assert!(
            e.contains("families[0].name") && e.contains("white space"),
            "{e}"
        );
        let e = err(&|t| t.replace("name = \"fr\"", "name = \"f.r\""));
        assert!(
            e.contains("families[0].name") && e.contains("separates"),
            "{e}"
        );
        // 60 characters are a name, but `<family>.exp-t10.s1` is not.
        let long = "f".repeat(60);
        let e = err(&|t| t.replace("name = \"fr\"", &format!("name = \"{long}\"")));
        assert!(
            e.contains("a run name made of them") && e.contains("bytes long"),
            "{e}"
        );
        let e = err(&|t| t.replace("name = \"sw\"", "name = \"..\""));
        assert!(
            e.contains("field `name`: name \"..\" starts with `.`"),
            "{e}"
        );
        let e = err(&|t| format!("{t}\n[baselines]\npure_rl_from = [2]\n"));
        assert!(e.contains("baselines.pure_rl_from"), "{e}");
        let e = err(&|t| t.replace("[budget]", "[budget]\nbogus = 1"));
        assert!(e.contains("bogus"), "{e}");
    }
}
