//! What a run will cost before it runs (`pedigree sweep|evolve --dry-run`):
//! its jobs with their env steps and scoring episodes, and the time they
//! take on this machine from per-job costs measured on a finished run (env
//! steps per second of a training job, seconds per scored episode), spread
//! over the workers in the order the manager hands the jobs out.

use std::fmt::Write as _;

use crate::config::{EvaluationConfig, EvolveConfig};
use crate::job::JobSpec;
use crate::records::{Job, Provenance, Species};
use crate::sweep::SweepConfig;

/// One planned training job.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedJob {
    /// Its name (a sweep's run name, or `specialist 2` / `child 5`).
    pub name: String,
    /// Training terrains.
    pub terrains: usize,
    /// Learner iterations.
    pub iterations: u64,
    /// Env steps over all envs.
    pub env_steps: u64,
    /// Env episodes of its scoring after training (the ladder on every
    /// scored terrain, twice where the mean and sampled actions are both
    /// scored, plus the checkpoints along the way).
    pub episodes: u64,
    /// Indices (into the plan) of the jobs it waits for: its parents.
    pub after: Vec<usize>,
}

/// Episodes of one scoring on `terrains` terrains, and of `along`
/// checkpoints on `train_terrains`.
fn episodes(e: &EvaluationConfig, terrains: usize, train_terrains: usize) -> u64 {
    let both = if e.stochastic { 1 } else { 2 };
    let ladder = (e.rungs * e.envs_per_rung * terrains * both) as u64;
    let along =
        (e.along.checkpoints * e.along.rungs * e.along.envs_per_rung * train_terrains) as u64;
    ladder + along
}

/// The jobs of a sweep: its parents, then every child, seed-major.
pub fn sweep_plan(cfg: &SweepConfig) -> Vec<PlannedJob> {
    let parents = cfg.parents();
    let all_terrains = cfg.all_terrains().len();
    let mut plan: Vec<PlannedJob> = parents
        .iter()
        .filter(|p| p.config.checkpoint.is_none())
        .map(|p| {
            let n = p.config.terrains.len();
            PlannedJob {
                name: p.name.clone(),
                terrains: n,
                iterations: cfg.specialist.iterations,
                env_steps: cfg.specialist.iterations * cfg.batch(n),
                episodes: episodes(&cfg.evaluation, all_terrains, n),
                after: Vec::new(),
            }
        })
        .collect();
    let trained: Vec<String> = plan.iter().map(|p| p.name.clone()).collect();
    for run in cfg.runs() {
        let n = cfg.family_terrains(run.family).len();
        let b = cfg.child_budget(n);
        let after = (0..2)
            .filter_map(|k| {
                let name = &parents[cfg.parent_of(run.family, k)].name;
                trained.iter().position(|t| t == name)
            })
            .collect();
        plan.push(PlannedJob {
            name: run.name,
            terrains: n,
            iterations: b.iterations,
            env_steps: b.env_steps.unwrap_or(0),
            episodes: episodes(&cfg.evaluation, n, n),
            after,
        });
    }
    plan
}

/// The most an evolution can cost under its limits: a specialist per
/// gen-0 terrain, then children up to `limits.max_species`, each on (at
/// most) every active terrain and scored on them, and each mutation round
/// scoring every species on its candidates. Which children are bred
/// depends on the scores, so this is an upper bound, not a schedule.
pub fn evolution_plan(cfg: &EvolveConfig) -> Vec<PlannedJob> {
    let gen0 = cfg.pool.terrains.len();
    let active = cfg.pool.max_active.min(gen0 + cfg.limits.max_mutations);
    let per_iteration = |terrains: usize| {
        (terrains * cfg.jobs.sims_per_terrain * cfg.jobs.envs_per_sim) as u64
            * cfg.job.ppo.steps_per_env as u64
    };
    let steps = |b: &pedigree_proto::BudgetConfig, terrains: usize| {
        let by_iterations = b.iterations * per_iteration(terrains);
        b.env_steps.map_or(by_iterations, |e| e.min(by_iterations))
    };
    let mut plan: Vec<PlannedJob> = (0..gen0)
        .map(|i| PlannedJob {
            name: format!("specialist {}", i + 1),
            terrains: 1,
            iterations: cfg.specialist.budget.iterations,
            env_steps: steps(&cfg.specialist.budget, 1),
            episodes: episodes(&cfg.evaluation, active, 1),
            after: Vec::new(),
        })
        .collect();
    let children = cfg.limits.max_species.saturating_sub(gen0);
    for c in 0..children {
        // Children wait for the specialists; later ones are bred from
        // earlier ones, but the workers keep busy with whichever pair is
        // ready, so the plan lays them side by side.
        let after = (0..gen0).collect();
        plan.push(PlannedJob {
            name: format!("child {}", c + 1),
            terrains: active,
            iterations: cfg.child.budget.iterations,
            env_steps: steps(&cfg.child.budget, active),
            episodes: episodes(&cfg.evaluation, active, active),
            after,
        });
    }
    // Mutation rounds: every species so far on each candidate.
    let e = &cfg.evaluation;
    let both = if e.stochastic { 1 } else { 2 };
    for m in 0..cfg.limits.max_mutations {
        let species = (gen0 + children * (m + 1) / (cfg.limits.max_mutations + 1)) as u64;
        plan.push(PlannedJob {
            name: format!("mutation round {}", m + 1),
            terrains: 0,
            iterations: 0,
            env_steps: 0,
            episodes: species
                * cfg.pool.candidates as u64
                * (e.rungs * e.envs_per_rung * both) as u64,
            after: vec![plan.len() - 1],
        });
    }
    plan
}

/// Per-job costs on this machine.
#[derive(Debug, Clone, PartialEq)]
pub struct Costs {
    /// Env steps per second of one training job (a worker's learner and
    /// its sim actors, sharing the machine with the other workers).
    pub train_steps_per_s: f64,
    /// Seconds per scored env episode (one env of a ladder rung).
    pub eval_s_per_episode: f64,
    /// Where they come from.
    pub source: String,
}

impl Costs {
    /// Measured on the 2-core VM (2026-12-20) by the standard sweep's
    /// parents, two workers sharing its cores: 1.15 M env steps in 722 and
    /// 750 s, 448 scored episodes in 29 and 34 s (docs/sweep.md). The
    /// fallback when no finished run is at hand.
    pub fn reference() -> Costs {
        Costs {
            train_steps_per_s: 1_560.0,
            eval_s_per_episode: 0.07,
            source: "the reference costs of docs/sweep.md (2-core VM, 2026-12-20)".into(),
        }
    }

    /// The costs a finished run measured: its trained species' env steps
    /// over their training seconds, and their scoring seconds over the
    /// episodes their jobs asked for. `None` without a trained species
    /// that recorded both.
    pub fn measured(species: &[Species], jobs: &[Job], what: &str) -> Option<Costs> {
        let (mut steps, mut train_s, mut eval_s, mut eps) = (0u64, 0.0, 0.0, 0u64);
        for s in species {
            let p = &s.provenance;
            if p.worker == Provenance::IMPORTED || p.train_s <= 0.0 || p.eval_s <= 0.0 {
                continue;
            }
            let Some(JobSpec::Train { train, eval }) =
                jobs.iter().find(|j| j.id == s.job).map(|j| &j.spec)
            else {
                continue;
            };
            let e = EvaluationConfig {
                rungs: eval.rungs,
                envs_per_rung: eval.envs_per_rung,
                max_distance: eval.max_distance,
                seed: eval.seed,
                stochastic: eval.stochastic,
                along: eval.along,
            };
            steps += p.env_steps;
            train_s += p.train_s;
            eval_s += p.eval_s;
            eps += episodes(&e, eval.terrains.len(), train.terrains.len());
        }
        (train_s > 0.0 && eps > 0).then(|| Costs {
            train_steps_per_s: steps as f64 / train_s,
            eval_s_per_episode: eval_s / eps as f64,
            source: what.to_string(),
        })
    }
}

/// A plan's cost on `workers` workers.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Seconds of each job, in plan order.
    pub job_s: Vec<f64>,
    /// Seconds from start to the last job's end, each job started on the
    /// first free worker once the jobs it waits for are done.
    pub wall_s: f64,
}

/// Lays `plan` on `workers` workers in order (as the manager hands jobs
/// out: a job starts on the first free worker once its parents are done).
pub fn estimate(plan: &[PlannedJob], costs: &Costs, workers: usize) -> Estimate {
    let job_s: Vec<f64> = plan
        .iter()
        .map(|j| {
            j.env_steps as f64 / costs.train_steps_per_s.max(1e-9)
                + j.episodes as f64 * costs.eval_s_per_episode
        })
        .collect();
    let mut free = vec![0.0f64; workers.max(1)];
    let mut done = vec![0.0f64; plan.len()];
    for (i, j) in plan.iter().enumerate() {
        let ready = j.after.iter().map(|&k| done[k]).fold(0.0, f64::max);
        let (w, _) = free
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .expect("at least one worker");
        let start = free[w].max(ready);
        done[i] = start + job_s[i];
        free[w] = done[i];
    }
    Estimate {
        wall_s: done.iter().copied().fold(0.0, f64::max),
        job_s,
    }
}

/// `--dry-run`'s text: the jobs, their budgets and the estimate.
pub fn text(what: &str, plan: &[PlannedJob], costs: &Costs, workers: usize) -> String {
    let est = estimate(plan, costs, workers);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{what}: {} jobs, {} env steps of training, {} scored episodes",
        plan.len(),
        plan.iter().map(|j| j.env_steps).sum::<u64>(),
        plan.iter().map(|j| j.episodes).sum::<u64>()
    );
    let _ = writeln!(
        out,
        "{:<28} {:>8} {:>10} {:>12} {:>9} {:>8}",
        "job", "terrains", "iterations", "env steps", "episodes", "minutes"
    );
    for (j, s) in plan.iter().zip(&est.job_s) {
        let _ = writeln!(
            out,
            "{:<28} {:>8} {:>10} {:>12} {:>9} {:>8.1}",
            j.name,
            j.terrains,
            j.iterations,
            j.env_steps,
            j.episodes,
            s / 60.0
        );
    }
    let _ = writeln!(
        out,
        "estimated: {:.0} minutes on {workers} worker(s) ({:.1} worker-hours), from {:.0} env steps/s per training job and {:.3} s per scored episode ({})",
        est.wall_s / 60.0,
        est.job_s.iter().sum::<f64>() / 3600.0,
        costs.train_steps_per_s,
        costs.eval_s_per_episode,
        costs.source
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn job(name: &str, env_steps: u64, episodes: u64, after: Vec<usize>) -> PlannedJob {
        PlannedJob {
            name: name.into(),
            terrains: 1,
            iterations: 1,
            env_steps,
            episodes,
            after,
        }
    }

    fn costs() -> Costs {
        Costs {
            train_steps_per_s: 1000.0,
            eval_s_per_episode: 0.5,
            source: "test".into(),
        }
    }

    #[test]
    fn jobs_go_to_the_first_free_worker_once_their_parents_are_done() {
        // Two parents of 100 s and 200 s, then three children of 60 s
        // that need both: the children start at 200 s, two at a time.
        let plan = vec![
            job("p0", 100_000, 0, vec![]),
            job("p1", 180_000, 40, vec![]),
            job("c0", 50_000, 20, vec![0, 1]),
            job("c1", 50_000, 20, vec![0, 1]),
            job("c2", 50_000, 20, vec![0, 1]),
        ];
        let e = estimate(&plan, &costs(), 2);
        assert_eq!(e.job_s, [100.0, 200.0, 60.0, 60.0, 60.0]);
        assert_eq!(e.wall_s, 200.0 + 60.0 + 60.0);
        // One worker: everything in a row.
        assert_eq!(estimate(&plan, &costs(), 1).wall_s, 480.0);
    }

    #[test]
    fn a_sweeps_plan_has_its_parents_then_every_child_with_its_budget() {
        let cfg = SweepConfig::from_toml_str(
            r#"
name = "sw"
seeds = [1, 2]
[[families]]
name = "fr"
[[families.parents]]
terrains = [{ kind = "flat", difficulty = 0.0 }]
[[families.parents]]
terrains = [{ kind = "rough", difficulty = 0.5 }]
[transitions]
step = [5]
[budget]
env_steps = 15_360
[specialist]
iterations = 10
[evaluation]
rungs = 4
envs_per_rung = 2
along = { checkpoints = 3, rungs = 2, envs_per_rung = 1 }
"#,
            Path::new("sweep.toml"),
        )
        .unwrap();
        let plan = sweep_plan(&cfg);
        // 2 parents, then (step, bc, rl, rl-p0) × 2 seeds.
        assert_eq!(plan.len(), 2 + 8);
        assert_eq!(plan[0].env_steps, 10 * 32 * 24);
        // Parents: the ladder on both terrains, mean and sampled (2 × 4 ×
        // 2 × 2 = 32), plus 3 checkpoints × 2 × 1 on their one terrain.
        assert_eq!(plan[0].episodes, 32 + 6);
        // Children: 10 iterations of 2 × 32 × 24 steps; waits for both.
        assert_eq!(plan[2].env_steps, 15_360);
        assert_eq!(plan[2].after, [0, 1]);
        assert_eq!(plan[2].episodes, 32 + 12);
        let text = text("sweep sw", &plan, &costs(), 2);
        assert!(text.contains("sweep sw: 10 jobs"), "{text}");
        assert!(text.contains("estimated: "), "{text}");
    }

    #[test]
    fn an_evolutions_plan_is_bounded_by_its_limits() {
        let cfg = EvolveConfig::from_toml_str(crate::config::MINIMAL, Path::new("e.toml")).unwrap();
        let plan = evolution_plan(&cfg);
        let specialists = plan
            .iter()
            .filter(|j| j.name.starts_with("specialist"))
            .count();
        let children = plan.iter().filter(|j| j.name.starts_with("child")).count();
        assert_eq!(specialists, cfg.pool.terrains.len());
        assert_eq!(specialists + children, cfg.limits.max_species);
        assert_eq!(
            plan.iter()
                .filter(|j| j.name.starts_with("mutation"))
                .count(),
            cfg.limits.max_mutations
        );
    }
}
