//! `pedigree compare RUN_A RUN_B`: two runs' scores side by side, each row
//! with whether one is *shown* above the other (the 95% intervals
//! separate), so a user who changed a config can tell whether it mattered.
//! Two sweeps compare arm by arm (over seeds) in each family they share;
//! two evolutions compare the best species per terrain they share and the
//! best union of each generation.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{anyhow, Result};
use pedigree_proto::ScoreInterval;
use pedigree_runtime::snapshot::Snapshot;
use pedigree_runtime::store;

use crate::lifelong;
use crate::sweep::{self, Stat};

/// One row: a name and the two runs' scores.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// What is compared (`fr / exp-t17 (union)`, `flat:0.00 best`).
    pub what: String,
    /// Run A's score.
    pub a: Option<ScoreInterval>,
    /// Run B's score.
    pub b: Option<ScoreInterval>,
}

impl Row {
    /// `A shown higher`, `B shown higher`, `not shown` or `–`.
    pub fn verdict(&self) -> &'static str {
        match (self.a, self.b) {
            (Some(a), Some(b)) if a.shown_above(&b) => "A shown higher",
            (Some(a), Some(b)) if b.shown_above(&a) => "B shown higher",
            (Some(_), Some(_)) => "not shown",
            _ => "–",
        }
    }
}

/// The rows of two sweeps: every (family, arm) and parent both have.
pub fn sweep_rows(a: &[sweep::FamilyResult], b: &[sweep::FamilyResult]) -> Vec<Row> {
    let mut rows = Vec::new();
    for fa in a {
        let Some(fb) = b.iter().find(|f| f.name == fa.name) else {
            continue;
        };
        for (k, pa) in fa.parents.iter().enumerate() {
            if let Some(pb) = fb.parents.get(k) {
                rows.push(Row {
                    what: format!("{} / parent p{k} (union)", fa.name),
                    a: pa.union,
                    b: pb.union,
                });
            }
        }
        for arm in &fa.arms {
            let Some(other) = fb.arms.iter().find(|x| x.arm.label == arm.arm.label) else {
                continue;
            };
            let of = |s: Option<Stat>| s.map(|s| s.interval);
            rows.push(Row {
                what: format!("{} / {} (union, over seeds)", fa.name, arm.arm.label),
                a: of(arm.union()),
                b: of(other.union()),
            });
        }
    }
    rows
}

/// The rows of two evolutions: the best species on each terrain both
/// pools hold (by kind, difficulty and seed) and the best union of each
/// generation both reached.
pub fn evolution_rows(a: &Snapshot, b: &Snapshot) -> Vec<Row> {
    let mut rows = Vec::new();
    for (ta, best_a) in a.best_per_terrain() {
        let Some((_, best_b)) = b
            .best_per_terrain()
            .into_iter()
            .find(|(tb, _)| tb.genome == ta.genome)
        else {
            continue;
        };
        rows.push(Row {
            what: format!("{} (best species)", ta.genome.label()),
            a: best_a.map(|x| x.1),
            b: best_b.map(|x| x.1),
        });
    }
    let (ga, gb) = (lifelong::generations(a), lifelong::generations(b));
    for ra in &ga {
        if let Some(rb) = gb.iter().find(|r| r.generation == ra.generation) {
            rows.push(Row {
                what: format!("generation {} (best union)", ra.generation),
                a: ra.best.map(|x| x.1),
                b: rb.best.map(|x| x.1),
            });
        }
    }
    rows
}

/// The comparison as markdown.
pub fn text(a: &Path, b: &Path, rows: &[Row], note: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# {} (A) against {} (B)\n", a.display(), b.display());
    let _ = writeln!(
        out,
        "{note} d* in m with its 95% interval; *shown* when the intervals separate.\n"
    );
    let _ = writeln!(out, "| what | A | B | verdict |\n|---|---|---|---|");
    let cell = |s: Option<ScoreInterval>| s.map_or("–".to_string(), |s| s.to_string());
    for r in rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} |",
            r.what,
            cell(r.a),
            cell(r.b),
            r.verdict()
        );
    }
    let count = |v: &str| rows.iter().filter(|r| r.verdict() == v).count();
    let _ = writeln!(
        out,
        "\n{} rows: A shown higher in {}, B in {}, neither in {}.",
        rows.len(),
        count("A shown higher"),
        count("B shown higher"),
        count("not shown")
    );
    out
}

/// Compares two run folders (both sweeps, or both evolutions).
pub fn compare(a: &Path, b: &Path) -> Result<String> {
    let (sa, sb) = (store::open_run(a)?, store::open_run(b)?);
    match (sweep::stored_config(a, &sa)?, sweep::stored_config(b, &sb)?) {
        (Some(ca), Some(cb)) => {
            let fa = sweep::collect(a, &sa, &ca)?;
            let fb = sweep::collect(b, &sb, &cb)?;
            Ok(text(
                a,
                b,
                &sweep_rows(&fa, &fb),
                "Two sweeps, arm by arm in the families both have (an arm's interval is over its seeds).",
            ))
        }
        (None, None) => {
            let (na, nb) = (Snapshot::read(&sa)?, Snapshot::read(&sb)?);
            Ok(text(
                a,
                b,
                &evolution_rows(&na, &nb),
                "Two evolutions: the best species on each terrain both pools hold, and each generation's best union (each over its own pool).",
            ))
        }
        _ => Err(anyhow!(
            "{} and {}: one is a sweep and the other an evolution; compare runs of one kind",
            a.display(),
            b.display()
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::fixtures::{family, s};

    #[test]
    fn rows_say_which_run_is_shown_higher() {
        let r = |a: f64, b: f64| Row {
            what: "x".into(),
            a: Some(s(a, 0.5)),
            b: Some(s(b, 0.5)),
        };
        assert_eq!(r(5.0, 3.0).verdict(), "A shown higher");
        assert_eq!(r(3.0, 5.0).verdict(), "B shown higher");
        assert_eq!(r(3.0, 3.5).verdict(), "not shown");
        let half = Row {
            what: "x".into(),
            a: None,
            b: Some(s(1.0, 0.1)),
        };
        assert_eq!(half.verdict(), "–");
    }

    #[test]
    fn two_sweeps_compare_the_arms_and_parents_they_share() {
        let a = vec![family(s(6.0, 0.4), s(3.0, 0.4))];
        let mut b = vec![family(s(4.0, 0.4), s(3.0, 0.4))];
        b[0].arms.retain(|x| x.arm.label != "rl");
        let rows = sweep_rows(&a, &b);
        // Two parents and the three arms both have.
        assert_eq!(rows.len(), 2 + 3, "{rows:?}");
        let early = rows.iter().find(|r| r.what.contains("exp-t5")).unwrap();
        assert_eq!(early.verdict(), "A shown higher");
        let md = text(Path::new("a"), Path::new("b"), &rows, "Two sweeps.");
        assert!(
            md.contains("A shown higher in 1, B in 0, neither in 4"),
            "{md}"
        );
    }
}
