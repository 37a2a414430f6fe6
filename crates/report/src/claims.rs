//! The paper's claims, judged on one family of a sweep across its seeds
//! (each seed one sample): (1) the best BC→RL child beats both parents on
//! the union, (2) early transitions beat late ones (the slope of union d\*
//! against the log transition point), (3) pure BC stays near the parents
//! while pure RL drifts (the BC loss, per seed), (4) efficiency: env steps
//! until the union d\* first reaches the better parent's. A score
//! comparison is *shown* only when the 95% intervals separate
//! (`pedigree_proto::Verdict`); the interval of an arm is over its seeds
//! ([`pedigree_proto::ScoreInterval::over_seeds`]).

use pedigree_evo::sweep::{ReportConfig, Variant};
use pedigree_proto::{t_quantile_975, ScoreInterval};

use crate::sweep::{ArmResult, FamilyResult};

/// A claim's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// A score comparison whose 95% intervals separate in the claimed direction.
    Shown,
    /// A score comparison whose intervals overlap or point the other way.
    NotShown,
    /// A claim about a trend (not a score) that holds in every seed.
    Holds,
    /// A trend that does not.
    DoesNotHold,
    /// The sweep lacks the runs to say.
    Untested,
}

impl Verdict {
    /// The verdict as `summary.md` prints it (bold).
    pub fn text(self) -> &'static str {
        match self {
            Verdict::Shown => "**shown**",
            Verdict::NotShown => "**not shown**",
            Verdict::Holds => "**holds**",
            Verdict::DoesNotHold => "**does not hold**",
            Verdict::Untested => "**cannot be tested**",
        }
    }

    fn of(v: pedigree_proto::Verdict) -> Verdict {
        match v {
            pedigree_proto::Verdict::Shown => Verdict::Shown,
            pedigree_proto::Verdict::NotShown => Verdict::NotShown,
        }
    }
}

/// The paper's four claims on one family, each with its numbers.
pub fn claims(fam: &FamilyResult, report: &ReportConfig) -> Vec<(Verdict, String)> {
    vec![
        beats_parents(fam),
        early_beats_late(fam, report.early_transition),
        bc_stays_rl_drifts(fam),
        efficiency(fam),
    ]
}

/// (1) The best BC→RL child (by its mean over seeds) beats both parents on
/// the union: its interval over seeds above both parents' intervals.
fn beats_parents(fam: &FamilyResult) -> (Verdict, String) {
    let ranked = fam.ranked();
    let parents: Option<Vec<ScoreInterval>> = fam.parents.iter().map(|p| p.union).collect();
    let (Some(b), Some(p)) = (ranked.first(), parents) else {
        return (
            Verdict::Untested,
            "(1) the best BC→RL child beats both parents: no child or parent has a union score."
                .into(),
        );
    };
    let u = b.union().expect("ranked arms have a union");
    let verdict = Verdict::of(pedigree_proto::Verdict::above_all(&u.interval, &p));
    let unfinished: Vec<String> = fam
        .parents
        .iter()
        .enumerate()
        .filter(|(_, p)| p.mastered != Some(true))
        .map(|(k, p)| {
            format!(
                "p{k} scores {} on its own terrain",
                p.own.map_or("–".to_string(), |o| o.to_string())
            )
        })
        .collect();
    let caveat = if unfinished.is_empty() {
        String::new()
    } else {
        format!(
            " **Parents unfinished**: {} (below the mastery threshold), so this is not PG-1's effect, whose parents are specialists.",
            unfinished.join("; ")
        )
    };
    (
        verdict,
        format!(
            "(1) the best BC→RL child beats both parents on the union: best child {} scores {} over {} seed(s) (per seed {}), the parents {} and {}.{caveat}",
            b.arm.label,
            u.interval,
            u.n,
            per_seed(&b.unions),
            p[0],
            p[1]
        ),
    )
}

/// Least-squares fit of `y = a + b·x` with the 95% interval of `b`
/// (Student's t with n − 2 degrees of freedom); `None` below three points
/// or without two distinct `x`.
pub fn slope_with_interval(points: &[(f64, f64)]) -> Option<(f64, f64, f64)> {
    let n = points.len();
    if n < 3 {
        return None;
    }
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n as f64;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n as f64;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx <= 1e-12 {
        return None;
    }
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let b = sxy / sxx;
    let a = my - b * mx;
    let rss: f64 = points.iter().map(|p| (p.1 - a - b * p.0).powi(2)).sum();
    let se = (rss / (n - 2) as f64 / sxx).sqrt();
    let half = t_quantile_975(n - 2) * se;
    Some((b, b - half, b + half))
}

/// (2) Early transitions beat late ones: the slope of each seed's union
/// d\* against ln(transition point) over every BC→RL run is *shown*
/// negative when its interval lies below zero.
fn early_beats_late(fam: &FamilyResult, early: u64) -> (Verdict, String) {
    let mut points: Vec<(f64, f64)> = Vec::new();
    let mut transitions: Vec<u64> = Vec::new();
    for a in fam
        .arms
        .iter()
        .filter(|a| a.arm.variant == Variant::Transition)
    {
        let Some(t) = a.arm.schedule.transition() else {
            continue;
        };
        for u in &a.unions {
            points.push(((t.max(1) as f64).ln(), u.d_star));
        }
        if !a.unions.is_empty() {
            transitions.push(t);
        }
    }
    transitions.sort();
    let Some((b, lo, hi)) = slope_with_interval(&points) else {
        return (
            Verdict::Untested,
            format!(
                "(2) early transitions beat late ones: needs union scores at two or more transition points (three runs or more); has {} run(s).",
                points.len()
            ),
        );
    };
    // Per tenfold later hand-over reads better than per e-fold.
    let k = std::f64::consts::LN_10;
    let mean_where = |keep: &dyn Fn(u64) -> bool| -> Option<f64> {
        let v: Vec<f64> = fam
            .ranked()
            .iter()
            .filter(|a| a.arm.schedule.transition().is_some_and(keep))
            .flat_map(|a| a.unions.iter().map(|u| u.d_star))
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let split = match (mean_where(&|t| t <= early), mean_where(&|t| t > early)) {
        (Some(e), Some(l)) => format!(
            " For reference, runs handing over at or before iteration {early} average {e:.2} m, later ones {l:.2} m."
        ),
        _ => String::new(),
    };
    (
        if hi < 0.0 {
            Verdict::Shown
        } else {
            Verdict::NotShown
        },
        format!(
            "(2) early transitions beat late ones: union d* changes by {:.2} m per tenfold later transition [95%: {:.2}, {:.2}] (least squares over {} runs, each seed one point, at transition points {}); shown when the whole interval is below 0.{split}",
            b * k,
            lo * k,
            hi * k,
            points.len(),
            transitions
                .iter()
                .map(|t| t.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    )
}

/// Mean BC loss over the first and the last tenth of one run's iterations.
fn first_last_tenth(a: &ArmResult, seed: usize) -> Option<(f64, f64)> {
    let c = a.curves.get(seed)?;
    let xs: Vec<f64> = c
        .bc_loss
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .collect();
    if xs.len() < 4 {
        return None;
    }
    let k = (xs.len() / 10).max(1);
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    Some((mean(&xs[..k]), mean(&xs[xs.len() - k..])))
}

/// (3) Pure BC stays near the parents while pure RL drifts: in every seed,
/// pure BC's BC loss (distance to the parents' actions) ends no higher
/// than it began, and pure RL's ends higher.
fn bc_stays_rl_drifts(fam: &FamilyResult) -> (Verdict, String) {
    let trends = |a: Option<&ArmResult>| -> Vec<(f64, f64)> {
        a.map(|a| {
            (0..a.curves.len())
                .filter_map(|s| first_last_tenth(a, s))
                .collect()
        })
        .unwrap_or_default()
    };
    let (bc, rl) = (
        trends(fam.arm(Variant::PureBc)),
        trends(fam.arm(Variant::PureRl)),
    );
    if bc.is_empty() || rl.is_empty() {
        return (
            Verdict::Untested,
            "(3) pure BC stays near the parents while pure RL drifts: a baseline's training log is missing.".into(),
        );
    }
    let list = |v: &[(f64, f64)]| {
        v.iter()
            .map(|(a, b)| format!("{a:.3} → {b:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let bc_stays = bc.iter().filter(|(a, b)| b <= a).count();
    let rl_drifts = rl.iter().filter(|(a, b)| b > a).count();
    (
        if bc_stays == bc.len() && rl_drifts == rl.len() {
            Verdict::Holds
        } else {
            Verdict::DoesNotHold
        },
        format!(
            "(3) pure BC stays near the parents while pure RL drifts (BC loss, mean of the first vs last tenth of iterations, per seed): pure BC {} (stays in {bc_stays} of {}), pure RL {} (drifts in {rl_drifts} of {}); holds when every seed agrees.",
            list(&bc),
            bc.len(),
            list(&rl),
            rl.len()
        ),
    )
}

/// Env steps at which a run's union d\* (point estimate) first reaches
/// `level`, from its checkpoints along the way and its end; `None` when it
/// never does within its budget.
pub fn steps_to_reach(points: &[(u64, ScoreInterval)], level: f64) -> Option<u64> {
    points
        .iter()
        .find(|(_, u)| u.d_star >= level)
        .map(|(steps, _)| *steps)
}

/// (4) Efficiency, the paper's word: env steps until the union d\* first
/// reaches the better parent's, for the best BC→RL arm against pure RL
/// from scratch and from each parent. *Shown* against a baseline when every
/// seed of the best arm gets there and its slowest seed is faster than the
/// baseline's fastest (a seed that never gets there is slower than any).
fn efficiency(fam: &FamilyResult) -> (Verdict, String) {
    let level = fam
        .parents
        .iter()
        .filter_map(|p| p.union.map(|u| u.d_star))
        .fold(f64::NAN, f64::max);
    let ranked = fam.ranked();
    let (Some(best), false) = (ranked.first(), level.is_nan()) else {
        return (
            Verdict::Untested,
            "(4) efficiency: needs a scored BC→RL child and scored parents.".into(),
        );
    };
    if fam.arms.iter().all(|a| a.along.iter().all(|p| p.len() < 2)) {
        return (
            Verdict::Untested,
            "(4) efficiency: no checkpoint was scored along the way (set `evaluation.along`), so only the end of each run is known.".into(),
        );
    }
    let reach = |a: &ArmResult| -> Vec<Option<u64>> {
        a.along.iter().map(|p| steps_to_reach(p, level)).collect()
    };
    let text = |v: &[Option<u64>]| -> String {
        v.iter()
            .map(|s| s.map_or("never".to_string(), |s| format!("{:.0}k", s as f64 / 1e3)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let ours = reach(best);
    let slowest = ours.iter().try_fold(0u64, |m, s| s.map(|s| m.max(s)));
    let baselines: Vec<&ArmResult> = fam
        .arms
        .iter()
        .filter(|a| matches!(a.arm.variant, Variant::PureRl | Variant::PureRlFrom(_)))
        .filter(|a| !a.along.is_empty())
        .collect();
    if baselines.is_empty() {
        return (
            Verdict::Untested,
            "(4) efficiency: no pure-RL baseline has results.".into(),
        );
    }
    let mut all_shown = true;
    let mut against = Vec::new();
    for b in &baselines {
        let theirs = reach(b);
        let fastest = theirs.iter().map(|s| s.unwrap_or(u64::MAX)).min();
        let shown = matches!((slowest, fastest), (Some(s), Some(f)) if s < f);
        all_shown &= shown;
        against.push(format!(
            "{} at {} ({})",
            b.arm.label,
            text(&theirs),
            if shown { "shown faster" } else { "not shown" }
        ));
    }
    (
        if all_shown {
            Verdict::Shown
        } else {
            Verdict::NotShown
        },
        format!(
            "(4) efficiency: env steps until the union d* (point estimate, checkpoints along the way and the end) first reaches the better parent's {level:.2} m: best BC→RL {} at {} per seed; {}. Shown against a baseline when every seed of the best arm gets there before the baseline's fastest seed (the best arm is picked by its final score, which favours it).",
            best.arm.label,
            text(&ours),
            against.join("; ")
        ),
    )
}

/// Each seed's point estimate: `5.21, 7.03, 6.40`.
fn per_seed(xs: &[ScoreInterval]) -> String {
    xs.iter()
        .map(|x| format!("{:.2}", x.d_star))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::fixtures::{family, s};
    use crate::sweep::Curve;
    use pedigree_proto::BlendSchedule;

    fn report() -> ReportConfig {
        ReportConfig {
            early_transition: 10,
            ..ReportConfig::default()
        }
    }

    #[test]
    fn a_child_beats_its_parents_only_when_the_intervals_separate() {
        let shown = claims(&family(s(5.0, 0.4), s(3.0, 0.4)), &report());
        assert_eq!(shown[0].0, Verdict::Shown, "{}", shown[0].1);
        assert!(shown[0].1.contains("5.00 [4.60, 5.40]"), "{}", shown[0].1);
        // Parents at 3 and 4 m against a 4 m threshold: p0 is unfinished.
        assert!(shown[0].1.contains("Parents unfinished"), "{}", shown[0].1);
        // Higher on the point estimate, but the interval reaches p1's.
        let overlapping = claims(&family(s(4.8, 0.4), s(3.0, 0.4)), &report());
        assert_eq!(overlapping[0].0, Verdict::NotShown, "{}", overlapping[0].1);
    }

    #[test]
    fn the_slope_and_its_interval_are_least_squares_with_students_t() {
        // y = 10 − 2x exactly: slope −2 with no spread.
        let exact: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, 10.0 - 2.0 * i as f64)).collect();
        let (b, lo, hi) = slope_with_interval(&exact).unwrap();
        assert!((b + 2.0).abs() < 1e-12 && (hi - lo).abs() < 1e-9);
        // Known answer: x = 0,1,2,3, y = 1,3,2,4: b = 0.8, residuals
        // ∓0.3, ±0.9, so se = √(1.8 / 2 / 5) = 0.4243 and, with t(2) =
        // 4.303, the interval is 0.8 ∓ 1.8256.
        let pts = [(0.0, 1.0), (1.0, 3.0), (2.0, 2.0), (3.0, 4.0)];
        let (b, lo, hi) = slope_with_interval(&pts).unwrap();
        assert!((b - 0.8).abs() < 1e-12);
        assert!(
            (lo + 1.0256).abs() < 1e-3 && (hi - 2.6256).abs() < 1e-3,
            "{lo} {hi}"
        );
        assert!(slope_with_interval(&pts[..2]).is_none());
        assert!(slope_with_interval(&[(1.0, 1.0), (1.0, 2.0), (1.0, 3.0)]).is_none());
    }

    /// A family whose transitions at 5, 50 and 500 score `at(t, seed)`.
    fn graded(at: impl Fn(u64, usize) -> f64) -> FamilyResult {
        let mut fam = family(s(5.0, 0.4), s(3.0, 0.4));
        fam.arms.retain(|a| a.arm.variant != Variant::Transition);
        for t in [5u64, 50, 500] {
            let mut a = crate::sweep::fixtures::arm(
                &format!("step-{t}"),
                Variant::Transition,
                BlendSchedule::Step { k: t },
                s(at(t, 0), 0.3),
            );
            a.unions = (0..3).map(|k| s(at(t, k), 0.3)).collect();
            a.along = a.unions.iter().map(|u| vec![(1000, *u)]).collect();
            fam.arms.push(a);
        }
        fam
    }

    #[test]
    fn early_beats_late_is_shown_by_a_slope_whose_interval_is_below_zero() {
        // 2 m lost per tenfold, seeds ±0.1 m apart.
        let falling = graded(|t, k| 9.0 - 2.0 * (t as f64).log10() + 0.1 * k as f64);
        let c = claims(&falling, &report());
        assert_eq!(c[1].0, Verdict::Shown, "{}", c[1].1);
        assert!(c[1].1.contains("by -2.00 m per tenfold"), "{}", c[1].1);
        // Flat on average, seeds far apart: not shown.
        let noisy = graded(|_, k| [2.0, 8.0, 5.0][k]);
        let c = claims(&noisy, &report());
        assert_eq!(c[1].0, Verdict::NotShown, "{}", c[1].1);
    }

    fn curve(bc: &[f64]) -> Curve {
        Curve {
            iteration: (0..bc.len()).map(|i| i as f64).collect(),
            score: vec![0.0; bc.len()],
            bc_loss: bc.to_vec(),
            reward: vec![0.0; bc.len()],
            bc_weight: vec![0.0; bc.len()],
        }
    }

    #[test]
    fn bc_stays_and_rl_drifts_must_hold_in_every_seed() {
        let mut fam = family(s(5.0, 0.4), s(3.0, 0.4));
        let falling = curve(&[4.0, 3.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        let rising = curve(&[1.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
        for a in &mut fam.arms {
            match a.arm.variant {
                Variant::PureBc => a.curves = vec![falling.clone(), falling.clone()],
                Variant::PureRl => a.curves = vec![rising.clone(), rising.clone()],
                _ => {}
            }
        }
        let c = claims(&fam, &report());
        assert_eq!(c[2].0, Verdict::Holds, "{}", c[2].1);
        assert!(c[2].1.contains("4.000 → 1.000"), "{}", c[2].1);
        // One pure-RL seed that comes back towards the parents breaks it.
        for a in &mut fam.arms {
            if a.arm.variant == Variant::PureRl {
                a.curves[1] = falling.clone();
            }
        }
        let c = claims(&fam, &report());
        assert_eq!(c[2].0, Verdict::DoesNotHold, "{}", c[2].1);
        assert!(c[2].1.contains("drifts in 1 of 2"), "{}", c[2].1);
    }

    #[test]
    fn efficiency_counts_env_steps_to_the_better_parents_level() {
        // Parents' unions 3 and 4 m: the level is 4 m.
        let mut fam = family(s(5.0, 0.4), s(3.0, 0.4));
        let climb = |at: &[(u64, f64)]| -> Vec<(u64, ScoreInterval)> {
            at.iter().map(|&(x, d)| (x, s(d, 0.5))).collect()
        };
        for a in &mut fam.arms {
            a.along = match a.arm.variant {
                // The best transition: 4 m after 100k and 200k steps.
                Variant::Transition if a.arm.label == "exp-t5" => vec![
                    climb(&[(100_000, 4.5), (400_000, 5.0)]),
                    climb(&[(100_000, 2.0), (200_000, 4.0), (400_000, 5.0)]),
                ],
                // Pure RL: 300k in one seed, never in the other.
                Variant::PureRl => vec![
                    climb(&[(100_000, 1.0), (300_000, 4.2)]),
                    climb(&[(100_000, 1.0), (400_000, 2.5)]),
                ],
                _ => a.along.clone(),
            };
        }
        assert_eq!(steps_to_reach(&fam.arms[0].along[1], 4.0), Some(200_000));
        assert_eq!(steps_to_reach(&fam.arms[3].along[1], 4.0), None);
        let c = claims(&fam, &report());
        assert_eq!(c[3].0, Verdict::Shown, "{}", c[3].1);
        assert!(c[3].1.contains("exp-t5 at 100k, 200k"), "{}", c[3].1);
        assert!(
            c[3].1.contains("rl at 300k, never (shown faster)"),
            "{}",
            c[3].1
        );
        // A baseline seed as fast as the best arm's slowest: not shown.
        for a in &mut fam.arms {
            if a.arm.variant == Variant::PureRl {
                a.along[0] = climb(&[(200_000, 4.0)]);
            }
        }
        let c = claims(&fam, &report());
        assert_eq!(c[3].0, Verdict::NotShown, "{}", c[3].1);
        // Nothing scored along the way: untested.
        for a in &mut fam.arms {
            a.along = a.along.iter().map(|p| vec![*p.last().unwrap()]).collect();
        }
        assert_eq!(claims(&fam, &report())[3].0, Verdict::Untested);
    }
}
