//! The paper's claims, judged on one family of a sweep: (1) the best BC→RL
//! child beats both parents on the union, (2) early transitions beat late
//! ones and both baselines, (3) the BC loss trend. A score comparison is
//! *shown* only when the 95% intervals separate (`pedigree_proto::Verdict`).

use pedigree_proto::ScoreInterval;

use pedigree_evo::sweep::Variant;

use crate::sweep::{ArmResult, FamilyResult, Metric};

/// A claim's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// A score comparison whose 95% intervals separate in the claimed direction.
    Shown,
    /// A score comparison whose intervals overlap or point the other way.
    NotShown,
    /// A claim about a trend (not a score) that holds on this sweep.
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

/// The paper's three claims on one family, with the numbers. A score
/// comparison is *shown* only when the 95% intervals separate.
pub fn claims(fam: &FamilyResult, early: u64) -> Vec<(Verdict, String)> {
    let mut out = Vec::new();
    let ranked = fam.ranked();
    // (1) The best BC→RL child beats both parents on the union.
    let parents: Option<Vec<ScoreInterval>> = fam.parents.iter().map(|p| p.union).collect();
    out.push(match (ranked.first(), parents) {
        (Some(b), Some(p)) => {
            let u = b.union().expect("ranked arms have a union").interval;
            (
                Verdict::of(pedigree_proto::Verdict::above_all(&u, &p)),
                format!(
                    "(1) the best BC→RL child beats both parents on the union: best child {} scores {u} on the union, the parents {} and {}.",
                    b.arm.label, p[0], p[1]
                ),
            )
        }
        _ => (
            Verdict::Untested,
            "(1) the best BC→RL child beats both parents: no child or parent has a union score.".into(),
        ),
    });
    // (2) Early transitions beat late ones, pure BC and pure RL.
    let mean_of = |xs: &[&ArmResult]| -> Option<ScoreInterval> {
        let v: Vec<ScoreInterval> = xs
            .iter()
            .filter_map(|a| a.union().map(|u| u.interval))
            .collect();
        ScoreInterval::mean_of(&v)
    };
    let (e, l): (Vec<&ArmResult>, Vec<&ArmResult>) = ranked
        .iter()
        .partition(|a| a.arm.schedule.transition().is_some_and(|t| t <= early));
    let bc = fam
        .arm(Variant::PureBc)
        .and_then(|a| a.union())
        .map(|u| u.interval);
    let rls: Vec<(String, ScoreInterval)> = fam
        .arms
        .iter()
        .filter(|a| matches!(a.arm.variant, Variant::PureRl | Variant::PureRlFrom(_)))
        .filter_map(|a| a.union().map(|u| (a.arm.label.clone(), u.interval)))
        .collect();
    out.push(match (mean_of(&e), mean_of(&l), bc, rls.is_empty()) {
        (Some(me), Some(ml), Some(bc), false) => {
            let mut others = vec![ml, bc];
            others.extend(rls.iter().map(|(_, r)| *r));
            (
                Verdict::of(pedigree_proto::Verdict::above_all(&me, &others)),
                format!(
                    "(2) early transitions (≤ {early} iterations: {}) beat late ones, pure BC and pure RL: early mean {me} vs late mean {ml} ({}), pure BC {bc}, {}.",
                    labels(&e),
                    labels(&l),
                    rls.iter()
                        .map(|(n, r)| format!("{n} {r}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        }
        _ => (
            Verdict::Untested,
            format!(
                "(2) early transitions beat late ones, pure BC and pure RL: needs scored early (≤ {early}) and late transitions and both baselines; early: {}; late: {}.",
                labels(&e),
                labels(&l)
            ),
        ),
    });
    // (3) Pure BC's BC loss falls while pure RL's rises.
    let trend = |a: Option<&ArmResult>| -> Option<(f64, f64)> {
        let c = a?.mean_curve(Metric::BcLoss);
        if c.len() < 4 {
            return None;
        }
        let k = (c.len() / 10).max(1);
        let mean = |s: &[(f64, f64)]| s.iter().map(|p| p.1).sum::<f64>() / s.len() as f64;
        Some((mean(&c[..k]), mean(&c[c.len() - k..])))
    };
    out.push(
        match (trend(fam.arm(Variant::PureBc)), trend(fam.arm(Variant::PureRl))) {
            (Some((b0, b1)), Some((r0, r1))) => (
                if b1 < b0 && r1 > r0 {
                    Verdict::Holds
                } else {
                    Verdict::DoesNotHold
                },
                format!(
                    "(3) pure BC's BC loss falls while pure RL's rises (mean of the first vs last tenth of iterations): pure BC {b0:.3} → {b1:.3} ({}), pure RL {r0:.3} → {r1:.3} ({}).",
                    if b1 < b0 { "falls" } else { "does not fall" },
                    if r1 > r0 { "rises" } else { "does not rise" }
                ),
            ),
            _ => (
                Verdict::Untested,
                "(3) pure BC's BC loss falls while pure RL's rises: a baseline's training log is missing.".into(),
            ),
        },
    );
    out
}

fn labels(xs: &[&ArmResult]) -> String {
    if xs.is_empty() {
        return "none".into();
    }
    xs.iter()
        .map(|a| a.arm.label.clone())
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::fixtures::{family, s};

    #[test]
    fn a_child_beats_its_parents_only_when_the_intervals_separate() {
        let shown = claims(&family(s(5.0, 0.4), s(3.0, 0.4)), 10);
        assert_eq!(shown[0].0, Verdict::Shown, "{}", shown[0].1);
        assert!(shown[0].1.contains("5.00 [4.60, 5.40]"), "{}", shown[0].1);
        // Higher on the point estimate, but the interval reaches p1's.
        let overlapping = claims(&family(s(4.8, 0.4), s(3.0, 0.4)), 10);
        assert_eq!(overlapping[0].0, Verdict::NotShown, "{}", overlapping[0].1);
    }

    #[test]
    fn early_transitions_must_clear_late_ones_and_both_baselines() {
        let shown = claims(&family(s(5.0, 0.4), s(3.0, 0.4)), 10);
        assert_eq!(shown[1].0, Verdict::Shown, "{}", shown[1].1);
        let close = claims(&family(s(5.0, 0.4), s(4.5, 0.4)), 10);
        assert_eq!(close[1].0, Verdict::NotShown, "{}", close[1].1);
        // Without training logs, claim (3) cannot be judged.
        assert_eq!(close[2].0, Verdict::Untested);
    }
}
