//! A family's table (each parent, the best and median BC→RL child, pure BC
//! and pure RL, per terrain and on the union) and the sweep's `summary.md`,
//! which states whether each of the paper's claims holds.

use std::fmt::Write as _;
use std::path::Path;

use pedigree_evo::records::JobState;
use pedigree_evo::sweep::{SweepConfig, Variant};
use pedigree_proto::Censoring;
use pedigree_runtime::snapshot::Snapshot;

use super::{ArmResult, FamilyResult, Stat};
use crate::claims::claims;
use crate::evolution as report;

/// One row of a family's table.
#[derive(Debug, Clone)]
pub struct TableRow {
    /// Who: `parent p0 (…)`, `best BC→RL (…)`, …
    pub who: String,
    /// Per terrain.
    pub terrains: Vec<Option<Stat>>,
    /// Over the union of the family's terrains.
    pub union: Option<Stat>,
}

/// The table: each parent, the best and median BC→RL child, pure BC and
/// pure RL.
pub fn table(fam: &FamilyResult) -> Vec<TableRow> {
    let mut rows = Vec::new();
    for (k, p) in fam.parents.iter().enumerate() {
        rows.push(TableRow {
            who: format!(
                "parent p{k} ({}{})",
                p.name,
                p.species
                    .as_ref()
                    .map(|s| format!(", {s}"))
                    .unwrap_or_default()
            ),
            terrains: p
                .scores
                .iter()
                .map(|s| s.and_then(|x| Stat::of(&[x])))
                .collect(),
            union: p.union.and_then(|x| Stat::of(&[x])),
        });
    }
    let arm_row = |who: String, a: &ArmResult| TableRow {
        who,
        terrains: (0..fam.terrains.len()).map(|t| a.terrain(t)).collect(),
        union: a.union(),
    };
    let ranked = fam.ranked();
    if let Some(b) = ranked.first() {
        rows.push(arm_row(format!("best BC→RL ({})", b.arm.label), b));
    }
    if !ranked.is_empty() {
        let m = ranked[(ranked.len() - 1) / 2];
        rows.push(arm_row(format!("median BC→RL ({})", m.arm.label), m));
    }
    for a in &fam.arms {
        let who = match a.arm.variant {
            Variant::Transition => continue,
            Variant::PureBc => "pure BC".to_string(),
            Variant::PureRl => "pure RL (scratch)".to_string(),
            Variant::PureRlFrom(p) => format!("pure RL (from p{p})"),
        };
        rows.push(arm_row(who, a));
    }
    rows
}

/// The table as CSV (mean, sd, seeds per column).
pub fn table_csv(fam: &FamilyResult, rows: &[TableRow]) -> String {
    let mut out = String::from("family,who");
    for t in fam
        .terrains
        .iter()
        .chain(std::iter::once(&"union".to_string()))
    {
        let _ = write!(out, ",{t} mean,{t} sd,{t} seeds,{t} lo,{t} hi,{t} censored");
    }
    out.push('\n');
    for r in rows {
        let _ = write!(out, "{},\"{}\"", fam.name, r.who);
        for s in r.terrains.iter().chain(std::iter::once(&r.union)) {
            match s {
                Some(s) => {
                    let _ = write!(
                        out,
                        ",{:.3},{:.3},{},{:.3},{:.3},{}",
                        s.mean,
                        s.sd,
                        s.n,
                        s.interval.lo,
                        s.interval.hi,
                        censored_name(s.interval.censored)
                    );
                }
                None => out.push_str(",,,0,,,"),
            }
        }
        out.push('\n');
    }
    out
}

/// How the table's CSV names a censoring: empty for none.
fn censored_name(c: Censoring) -> &'static str {
    if c == Censoring::None {
        ""
    } else {
        c.name()
    }
}

/// `summary.md`.
pub fn summary(
    cfg: &SweepConfig,
    families: &[FamilyResult],
    snap: &Snapshot,
    report_dir: &Path,
) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Sweep {}\n", cfg.name);
    let runs = cfg.runs();
    let done = families
        .iter()
        .flat_map(|f| f.arms.iter())
        .map(|a| a.scores.len())
        .sum::<usize>();
    let _ = writeln!(
        out,
        "{} of {} children trained ({} arms × {} seed(s) × {} famil{}); every child {} env steps. Scores: d* (m), the treat distance fetched with probability ½, from a ladder of {} rungs up to {} m × {} episodes each per terrain, {}, with 95% intervals; union = mean over the family's terrains (their independent errors in quadrature). An arm's interval is over its seeds, each seed one sample (Student's t on the seeds' union d*, never narrower than the ladders' own interval). A comparison is *shown* only when the intervals separate.{}\n",
        done,
        runs.len(),
        cfg.arms().len(),
        cfg.seeds.len(),
        cfg.families.len(),
        if cfg.families.len() == 1 { "y" } else { "ies" },
        cfg.budget.env_steps,
        cfg.evaluation.rungs,
        cfg.evaluation.max_distance,
        cfg.evaluation.envs_per_rung,
        if cfg.evaluation.stochastic { "sampled actions" } else { "policy mean" },
        if snap.complete { "" } else { " **The sweep is not complete: the figures show the runs done so far.**" }
    );
    for (f, fam) in families.iter().enumerate() {
        let _ = writeln!(out, "## Family {}\n", fam.name);
        let b = cfg.child_budget(fam.terrains.len());
        let parents: Vec<String> = fam
            .parents
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let how = match &cfg.families[f].parents[k].checkpoint {
                    Some(c) => format!("from {}", c.display()),
                    None => "trained by the sweep".into(),
                };
                format!("p{k} = {} ({how})", p.name)
            })
            .collect();
        let _ = writeln!(
            out,
            "Parents: {}. Each child: {} iterations ({} env steps) on {}, each terrain relabelled by the parent whose niche it is.\n",
            parents.join(", "),
            b.iterations,
            b.env_steps.unwrap_or(0),
            fam.terrains.join(" + ")
        );
        let _ = writeln!(
            out,
            "Figures: `fig2_{0}.png` (CSV `fig2_{0}.csv`), `fig3_{0}.png` (CSV `fig3_{0}.csv`); table `table_{0}.csv`; union d* along each run `along_{0}.csv`.\n",
            fam.name
        );
        let rows = table(fam);
        let _ = write!(out, "| who |");
        for t in &fam.terrains {
            let _ = write!(out, " {t} |");
        }
        let _ = writeln!(out, " union |");
        let _ = writeln!(out, "|---|{}---|", "---|".repeat(fam.terrains.len()));
        for r in &rows {
            let _ = write!(out, "| {} |", r.who);
            for s in r.terrains.iter().chain(std::iter::once(&r.union)) {
                let _ = write!(out, " {} |", Stat::text(*s));
            }
            out.push('\n');
        }
        let _ = writeln!(
            out,
            "\n(d* in m: mean over seeds, ± sample sd where there is more than one seed, [95% interval]; ≥ / ≤: beyond the ladder's last / first rung)\n"
        );
        let _ = writeln!(out, "Claims of the paper, on this sweep:\n");
        for (v, text) in claims(fam, &cfg.report) {
            let _ = writeln!(out, "- {} — {text}", v.text());
        }
        let ranked = fam.ranked();
        let _ = writeln!(out, "\nTransitions by final union score (best first):\n");
        for (i, a) in ranked.iter().enumerate() {
            let _ = writeln!(
                out,
                "{}. {} (transition at iteration {}): {}",
                i + 1,
                a.arm.label,
                a.arm
                    .schedule
                    .transition()
                    .map(|t| t.to_string())
                    .unwrap_or("—".into()),
                Stat::text(a.union())
            );
        }
        let missing: Vec<String> = fam
            .arms
            .iter()
            .flat_map(|a| a.missing.iter())
            .map(|(n, s)| format!("{n} ({s})"))
            .collect();
        if !missing.is_empty() {
            let _ = writeln!(out, "\nRuns without a result: {}.", missing.join(", "));
        }
        out.push('\n');
    }
    let failed: Vec<String> = snap
        .jobs
        .iter()
        .filter(|j| j.state == JobState::Failed)
        .map(|j| {
            format!(
                "- job {} ({}): {}",
                j.id,
                j.spec.kind(),
                j.failures.last().cloned().unwrap_or_default()
            )
        })
        .collect();
    if !failed.is_empty() {
        let _ = writeln!(out, "## Failed jobs\n\n{}\n", failed.join("\n"));
    }
    let _ = writeln!(out, "## Species\n");
    out.push_str(&report::species_table(
        snap,
        Some(cfg.report.master_threshold),
    ));
    let _ = writeln!(out, "\n## Policy mean against sampled actions\n");
    out.push_str(&report::mean_vs_sampled(snap));
    out.push('\n');
    let _ = writeln!(out, "## Watch the best species walk\n");
    out.push_str(&report::best_table(snap, report_dir));
    let _ = writeln!(
        out,
        "\nThe pedigree of the sweep's species: `pedigree.svg`, its scores `scores.csv` / `scores.png`, its event log `pedigree.md`."
    );
    out
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::s;
    use super::super::Stat;
    use super::*;

    #[test]
    fn table_cells_carry_the_interval_and_the_censoring() {
        let mut top = s(20.0, 0.0);
        top.lo = 18.0;
        top.censored = Censoring::Above;
        assert_eq!(Stat::text(Stat::of(&[top])), "≥ 20.000 [18.00, 20.00]");
        // Two seeds 2 m apart: Student's t with one degree of freedom
        // (12.706 · 1.414 / √2 = 12.71), far wider than the ladders' ±0.35.
        let two = Stat::of(&[s(2.0, 0.5), s(4.0, 0.5)]).unwrap();
        assert_eq!(Stat::text(Some(two)), "3.000 ± 1.414 [-9.71, 15.71]");
    }
}
