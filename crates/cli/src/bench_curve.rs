//! `pedigree bench learn-curve`: how fast a job learns on this machine.
//! Each seed trains the job in process (`pedigree train`, the whole machine
//! to itself) for a wall-clock budget; the bench reads its training log
//! (time until the training curriculum's median d first reaches 3 m and
//! 5 m, σ, learning rate, KL) and scores its last checkpoint by d* on the
//! ladder, policy mean and sampled actions, and the few written before it:
//! a run's final policy now and then sits in a passing dip
//! (docs/learning.md), so the median of the last few stands beside the
//! last one's score.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use pedigree_learn::log::{column, Metrics};
use pedigree_learn::RunFolder;
use pedigree_proto::commands::EvalArgs;
use pedigree_proto::{TerrainEval, TrainConfig};
use serde::Serialize;

/// Arguments of `pedigree bench learn-curve`.
#[derive(clap::Args)]
pub struct LearnCurveArgs {
    /// Job file (TOML) to train.
    job: PathBuf,
    /// Seeds `first-seed..first-seed + N`, one run each, one after another.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// The first seed (to add seeds to a measurement without rerunning
    /// the ones already made).
    #[arg(long, default_value_t = 1)]
    first_seed: u64,
    /// Wall-clock minutes per run.
    #[arg(long, default_value_t = 4.0)]
    minutes: f64,
    /// Where the runs go (`<out>/<job name>-s<seed>/`); must not hold them yet.
    #[arg(long, default_value = "runs/bench-curve")]
    out: PathBuf,
    /// Seed of the scoring envs (the same for every run).
    #[arg(long, default_value_t = 1000)]
    eval_seed: u64,
    /// The ladder's longest treat distance, m (`pedigree eval
    /// --max-distance`). Its 16 rungs are 2.6 m apart at the default 40;
    /// 8 puts them 0.5 m apart, which a policy below 3 m needs: at 40 one
    /// that never leaves a stair pyramid's 1 m platform still scores
    /// between the 0.5 m and 3.1 m rungs.
    #[arg(long, default_value_t = 40.0)]
    max_distance: f32,
    /// How many of the last checkpoints to score (the job's
    /// `checkpoint_every` iterations apart, the last included): their
    /// median d* (policy mean) is reported beside the last one's, so one
    /// collapsed final policy does not decide a run. 1 scores the last only.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=20))]
    last_checkpoints: u64,
    /// Write a checkpoint every N iterations instead of the job's
    /// `checkpoint_every` (checkpoints do not change a run): how far apart
    /// the last checkpoints scored are. The dips of docs/learning.md last
    /// 20–40 iterations on flat ground, so 20 with `--last-checkpoints 5`
    /// guards the last one by its neighbours, not by an earlier stage.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    checkpoint_every: Option<u64>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// What one seed's run showed.
#[derive(Debug, Serialize)]
struct SeedResult {
    seed: u64,
    run: PathBuf,
    iterations: usize,
    env_steps: f64,
    minutes: f64,
    /// Minutes until the training curriculum's median d first reached 3 m / 5 m.
    minutes_to_3m: Option<f64>,
    minutes_to_5m: Option<f64>,
    std_first: f64,
    std_last: f64,
    /// Share of iterations whose learning rate sat at the adaptive rule's floor.
    lr_at_floor: f64,
    lr_median_last_half: f64,
    kl_median_last_half: f64,
    /// d* per terrain of the last checkpoint (policy mean, with sampled beside it).
    scores: Vec<TerrainEval>,
    /// The checkpoints scored before the last, oldest first.
    earlier: Vec<EarlierCheckpoint>,
    /// Per terrain, the median d* (policy mean) of the earlier checkpoints
    /// and the last together.
    median_of_last: Vec<f64>,
}

/// One checkpoint written before a run's last, scored as the last is.
#[derive(Debug, Serialize)]
struct EarlierCheckpoint {
    iteration: u64,
    scores: Vec<TerrainEval>,
}

/// The manifests of the `count` checkpoints written just before the one
/// with the highest iteration in `dir`, oldest first.
fn earlier_checkpoints(dir: &Path, count: usize) -> Result<Vec<(u64, PathBuf)>> {
    let mut written = pedigree_learn::folder::written_checkpoints(dir)
        .with_context(|| dir.display().to_string())?;
    written.pop();
    let from = written.len().saturating_sub(count);
    Ok(written.split_off(from))
}

/// Per terrain, the median d* (policy mean) over `last` and `earlier`.
fn median_of_last(last: &[TerrainEval], earlier: &[EarlierCheckpoint]) -> Vec<f64> {
    (0..last.len())
        .map(|t| {
            median(
                earlier
                    .iter()
                    .filter_map(|e| e.scores.get(t))
                    .chain(std::iter::once(&last[t]))
                    .map(|s| s.score.d_star)
                    .collect(),
            )
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    pedigree_sim::score::quantile(&v, 0.5)
}

/// The job file of one seed: the job as loaded (its base files laid under
/// it, its paths absolute) with its name, learner seed and env seed set,
/// and `checkpoint_every` where one is given. It
/// is written into `--out`, away from the job's folder, so a relative `base`,
/// URDF or checkpoint copied as it was would be looked for there.
fn seeded_job(
    cfg: &TrainConfig,
    seed: u64,
    checkpoint_every: Option<u64>,
) -> Result<(String, String)> {
    let mut seeded = cfg.with_absolute_paths();
    seeded.name = format!("{}-s{seed}", cfg.name);
    seeded.seed = seed;
    seeded.env.seed = seed;
    seeded.checkpoint_every = checkpoint_every.unwrap_or(cfg.checkpoint_every);
    Ok((seeded.name.clone(), toml::to_string_pretty(&seeded)?))
}

fn summarise(
    run: &Path,
    seed: u64,
    minutes: f64,
    scores: Vec<TerrainEval>,
    earlier: Vec<EarlierCheckpoint>,
) -> Result<SeedResult> {
    let m = Metrics::read(&RunFolder::new(run).metrics_csv())?;
    let col = |name: &str| m.require(name);
    let (collect, update) = (col(column::COLLECT_S)?, col(column::UPDATE_S)?);
    let mut t = 0.0;
    let elapsed: Vec<f64> = collect
        .iter()
        .zip(&update)
        .map(|(c, u)| {
            t += (c + u) / 60.0;
            t
        })
        .collect();
    let score = col(column::SCORE)?;
    let reach = |d: f64| score.iter().position(|&s| s >= d).map(|i| elapsed[i]);
    let std = col(column::MEAN_STD)?;
    let lr = col(column::LEARNING_RATE)?;
    let kl = col(column::KL)?;
    let half = m.len() / 2;
    Ok(SeedResult {
        seed,
        run: run.to_path_buf(),
        iterations: m.len(),
        env_steps: col(column::ENV_STEPS)?.last().copied().unwrap_or(0.0),
        minutes: elapsed.last().copied().unwrap_or(minutes),
        minutes_to_3m: reach(3.0),
        minutes_to_5m: reach(5.0),
        std_first: std.first().copied().unwrap_or(f64::NAN),
        std_last: std.last().copied().unwrap_or(f64::NAN),
        lr_at_floor: lr.iter().filter(|&&x| x <= 1.01e-5).count() as f64 / m.len().max(1) as f64,
        lr_median_last_half: median(lr[half..].to_vec()),
        kl_median_last_half: median(kl[half..].to_vec()),
        median_of_last: median_of_last(&scores, &earlier),
        scores,
        earlier,
    })
}

/// `pedigree bench learn-curve`.
pub fn learn_curve(args: &LearnCurveArgs) -> Result<()> {
    if args.seeds == 0 || !args.minutes.is_finite() || args.minutes <= 0.0 {
        bail!("--seeds must be at least 1 and --minutes positive");
    }
    let cfg = TrainConfig::from_file(&args.job)?;
    // Refused now, not after the training it would score.
    let scoring = EvalArgs {
        max_distance: args.max_distance,
        ..EvalArgs::new(&args.job)
    };
    pedigree_eval::checked_ladder_plan(&scoring, &cfg.env)?;
    std::fs::create_dir_all(&args.out).with_context(|| args.out.display().to_string())?;
    let exe = std::env::current_exe()?;
    let mut results = Vec::new();
    for seed in args.first_seed..args.first_seed.saturating_add(args.seeds) {
        let (name, text) = seeded_job(&cfg, seed, args.checkpoint_every)?;
        let run = args.out.join(&name);
        if run.exists() {
            bail!(
                "{} exists: give another --out, or remove it to measure again",
                run.display()
            );
        }
        let file = args.out.join(format!("{name}.toml"));
        std::fs::write(&file, text).with_context(|| file.display().to_string())?;
        eprintln!(
            "learn-curve: seed {seed}: training {name} for {} min",
            args.minutes
        );
        let status = Command::new(&exe)
            .arg("train")
            .arg(&file)
            .arg("--out")
            .arg(&args.out)
            .arg("--max-minutes")
            .arg(args.minutes.to_string())
            .stdout(std::process::Stdio::null())
            .status()
            .context("starting pedigree train")?;
        if !status.success() {
            bail!("pedigree train {} exited with {status}", file.display());
        }
        eprintln!("learn-curve: seed {seed}: scoring {}", run.display());
        let checkpoints = RunFolder::new(&run).checkpoints();
        let score = |manifest: &Path| {
            pedigree_eval::ladder_of_checkpoint(
                manifest,
                &cfg.env,
                args.eval_seed,
                args.max_distance,
            )
        };
        let scores = score(&checkpoints)?;
        let mut earlier = Vec::new();
        for (iteration, manifest) in
            earlier_checkpoints(&checkpoints, args.last_checkpoints as usize - 1)?
        {
            eprintln!("learn-curve: seed {seed}: scoring {}", manifest.display());
            earlier.push(EarlierCheckpoint {
                iteration,
                scores: score(&manifest)?,
            });
        }
        results.push(summarise(&run, seed, args.minutes, scores, earlier)?);
    }
    let per_terrain: Vec<serde_json::Value> = cfg
        .env
        .terrains
        .iter()
        .enumerate()
        .map(|(t, g)| {
            serde_json::json!({
                "terrain": g.to_string(),
                "median_d_star_mean": median(results.iter().map(|r| r.scores[t].score.d_star).collect()),
                "median_d_star_sampled": median(results.iter().filter_map(|r| r.scores[t].sampled.map(|s| s.d_star)).collect()),
                "median_of_last_d_star_mean": median(results.iter().map(|r| r.median_of_last[t]).collect()),
            })
        })
        .collect();
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "job": args.job,
                "minutes": args.minutes,
                "max_distance": args.max_distance,
                "last_checkpoints": args.last_checkpoints,
                "checkpoint_every": args.checkpoint_every.unwrap_or(cfg.checkpoint_every),
                "seeds": results,
                "median_over_seeds": per_terrain,
            }))?
        );
        return Ok(());
    }
    println!(
        "{}: {} seed(s) × {} min on this machine; d* (m) [95%] of the last checkpoint by the ladder to {} m, and the median d* mean of the last {} checkpoints ({} iterations apart)",
        args.job.display(),
        args.seeds,
        args.minutes,
        args.max_distance,
        args.last_checkpoints,
        args.checkpoint_every.unwrap_or(cfg.checkpoint_every)
    );
    println!(
        "{:>4} {:>6} {:>9} {:>7} {:>7} {:>13} {:>9} {:>9} {:<26} {:<26} {:>8}",
        "seed",
        "iters",
        "steps",
        "to 3 m",
        "to 5 m",
        "σ first→last",
        "lr floor",
        "kl",
        "d* mean",
        "d* sampled",
        "last N"
    );
    let opt = |x: Option<f64>| x.map_or_else(|| "–".into(), |m| format!("{m:.1}"));
    for r in &results {
        for (t, s) in r.scores.iter().enumerate() {
            let head = if t == 0 {
                format!(
                    "{:>4} {:>6} {:>9.0} {:>7} {:>7} {:>6.3}→{:<6.3} {:>8.0}% {:>9.4}",
                    r.seed,
                    r.iterations,
                    r.env_steps,
                    opt(r.minutes_to_3m),
                    opt(r.minutes_to_5m),
                    r.std_first,
                    r.std_last,
                    100.0 * r.lr_at_floor,
                    r.kl_median_last_half
                )
            } else {
                " ".repeat(78)
            };
            println!(
                "{head} {:<26} {:<26} {:>8.2} {}",
                s.score.to_string(),
                s.sampled.map_or_else(|| "–".into(), |x| x.to_string()),
                r.median_of_last[t],
                s.terrain
            );
        }
    }
    for v in &per_terrain {
        println!(
            "median over seeds on {}: d* mean {:.2} m, sampled {:.2} m; of the last {} checkpoints' medians {:.2} m",
            v["terrain"].as_str().unwrap_or(""),
            v["median_d_star_mean"].as_f64().unwrap_or(f64::NAN),
            v["median_d_star_sampled"].as_f64().unwrap_or(f64::NAN),
            args.last_checkpoints,
            v["median_of_last_d_star_mean"].as_f64().unwrap_or(f64::NAN)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use pedigree_proto::ScoreInterval;

    fn eval_of(d_star: f64) -> TerrainEval {
        TerrainEval {
            terrain: "flat:0:0".into(),
            score: ScoreInterval::exact(d_star),
            actions: "mean".into(),
            treats_per_episode: 0.0,
            mean_return: None,
            episodes: 128,
            sampled: None,
        }
    }

    #[test]
    fn the_earlier_checkpoints_are_the_ones_just_before_the_last() {
        let dir = tempfile::tempdir().unwrap();
        for f in [
            "ckpt_000100.json",
            "ckpt_000200.json",
            "ckpt_000300.json",
            "ckpt_000327.json",
            "latest.json",
        ] {
            std::fs::write(dir.path().join(f), b"{}").unwrap();
        }
        let iterations = |n| -> Vec<u64> {
            earlier_checkpoints(dir.path(), n)
                .unwrap()
                .into_iter()
                .map(|(i, _)| i)
                .collect()
        };
        assert_eq!(iterations(2), vec![200, 300]);
        assert_eq!(iterations(0), Vec::<u64>::new(), "the last only");
        assert_eq!(iterations(9), vec![100, 200, 300], "all there are");
    }

    #[test]
    fn one_collapsed_last_checkpoint_does_not_decide_the_median_of_the_last() {
        let earlier = [9.06, 3.13].map(|d| EarlierCheckpoint {
            iteration: 0,
            scores: vec![eval_of(d)],
        });
        assert_eq!(median_of_last(&[eval_of(0.5)], &earlier), vec![3.13]);
        assert_eq!(median_of_last(&[eval_of(0.5)], &[]), vec![0.5]);
    }

    #[test]
    fn a_seeded_job_written_elsewhere_finds_the_base_and_robot_of_the_job_it_came_from() {
        let dir = tempfile::tempdir().unwrap();
        let (jobs, recipes, out) = (
            dir.path().join("jobs"),
            dir.path().join("recipes"),
            dir.path().join("out"),
        );
        for d in [&jobs, &recipes, &out] {
            std::fs::create_dir_all(d).unwrap();
        }
        std::fs::write(recipes.join("base.toml"), "[ppo]\nsteps_per_env = 7\n").unwrap();
        std::fs::write(jobs.join("pup.urdf"), pedigree_sim::robot::PUP_URDF).unwrap();
        let job = jobs.join("job.toml");
        std::fs::write(
            &job,
            "base = \"../recipes/base.toml\"\nname = \"j\"\n[env]\nnum_envs = 4\n[env.robot]\nurdf = \"pup.urdf\"\n",
        )
        .unwrap();
        let cfg = TrainConfig::from_file(&job).unwrap();
        let (name, text) = seeded_job(&cfg, 3, None).unwrap();
        assert_eq!(name, "j-s3");
        let copy = out.join("j-s3.toml");
        std::fs::write(&copy, text).unwrap();
        let seeded = TrainConfig::from_file(&copy).unwrap();
        assert_eq!((seeded.seed, seeded.env.seed), (3, 3));
        assert_eq!(seeded.ppo.steps_per_env, 7, "the base's field");
        let urdf = seeded.env.robot.urdf.clone().unwrap();
        assert!(urdf.is_absolute() && urdf.exists(), "{}", urdf.display());
        // Nothing else of the job changed.
        let mut back = seeded.clone();
        back.name = cfg.name.clone();
        back.seed = cfg.seed;
        back.env.seed = cfg.env.seed;
        assert_eq!(back, cfg.with_absolute_paths());
        // --checkpoint-every sets that field and no other.
        let (_, text) = seeded_job(&cfg, 3, Some(20)).unwrap();
        std::fs::write(&copy, text).unwrap();
        let mut every = TrainConfig::from_file(&copy).unwrap();
        assert_eq!(every.checkpoint_every, 20);
        every.checkpoint_every = seeded.checkpoint_every;
        assert_eq!(every, seeded);
    }
}
