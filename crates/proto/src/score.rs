//! The terrain score as it travels between processes and into the store:
//! **d\***, the treat distance a policy fetches from with probability ½
//! (where PG-1's eq.-1 curriculum saturates), with a 95% interval, and the
//! rule that decides when one score is *shown* to beat another.

use std::fmt;

use serde::{Deserialize, Serialize};

/// Whether d\* lies inside the distances that were tried, or beyond them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Censoring {
    /// The success curve crosses ½ inside the tried distances.
    #[default]
    None,
    /// Even the shortest distance is fetched less often than not: d\* ≤ the value.
    Below,
    /// Even the longest distance is fetched more often than not: d\* ≥ the value.
    Above,
}

impl Censoring {
    /// Its name in files and the store: `none`, `below` or `above` (as serde writes it).
    pub fn name(self) -> &'static str {
        match self {
            Censoring::None => "none",
            Censoring::Below => "below",
            Censoring::Above => "above",
        }
    }

    /// The censoring called `name` (see [`Censoring::name`]).
    pub fn from_name(name: &str) -> Option<Censoring> {
        [Censoring::None, Censoring::Below, Censoring::Above]
            .into_iter()
            .find(|c| c.name() == name)
    }

    /// The prefix a printed score carries: `≤ `, `≥ ` or nothing.
    pub fn prefix(self) -> &'static str {
        match self {
            Censoring::None => "",
            Censoring::Below => "≤ ",
            Censoring::Above => "≥ ",
        }
    }
}

/// d\* in metres with its 95% interval `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoreInterval {
    /// The point estimate, m.
    pub d_star: f64,
    /// Lower end of the 95% interval, m.
    pub lo: f64,
    /// Upper end of the 95% interval, m.
    pub hi: f64,
    /// Whether the point estimate sits at an end of the tried distances.
    #[serde(default)]
    pub censored: Censoring,
}

impl ScoreInterval {
    /// A score known exactly (no interval): `lo = hi = d_star`.
    pub fn exact(d_star: f64) -> ScoreInterval {
        ScoreInterval {
            d_star,
            lo: d_star,
            hi: d_star,
            censored: Censoring::None,
        }
    }

    /// True when this score is *shown* to be higher than `other`: the
    /// intervals separate (this one's lower end above the other's upper end).
    pub fn shown_above(&self, other: &ScoreInterval) -> bool {
        self.lo > other.hi
    }

    /// The mean of several independently measured scores (a union of
    /// terrains, or seeds). Each terrain is scored by its own episodes, so
    /// the errors add in quadrature, each side of the interval on its own:
    /// `lo = mean − √Σ(dᵢ − loᵢ)² / n`, `hi = mean + √Σ(hiᵢ − dᵢ)² / n`.
    pub fn mean_of(scores: &[ScoreInterval]) -> Option<ScoreInterval> {
        if scores.is_empty() {
            return None;
        }
        let n = scores.len() as f64;
        let avg = |f: fn(&ScoreInterval) -> f64| scores.iter().map(f).sum::<f64>() / n;
        let spread = |f: fn(&ScoreInterval) -> f64| {
            scores.iter().map(|s| f(s).powi(2)).sum::<f64>().sqrt() / n
        };
        let d_star = avg(|s| s.d_star);
        let censored = if scores.iter().any(|s| s.censored == Censoring::Above) {
            Censoring::Above
        } else if scores.iter().all(|s| s.censored == Censoring::Below) {
            Censoring::Below
        } else {
            Censoring::None
        };
        Some(ScoreInterval {
            d_star,
            lo: d_star - spread(|s| s.d_star - s.lo),
            hi: d_star + spread(|s| s.hi - s.d_star),
            censored,
        })
    }

    /// The mean over seeds, each seed one sample of the policy a run
    /// trains: `mean ± t₀.₉₇₅(n−1)·sd/√n` (Student's t over the seeds'
    /// point estimates), never narrower than [`Self::mean_of`]'s interval
    /// from the ladders alone, so three seeds that happen to agree do not
    /// claim more than their episodes can show. One seed gives its own
    /// interval.
    pub fn over_seeds(seeds: &[ScoreInterval]) -> Option<ScoreInterval> {
        let ladder = Self::mean_of(seeds)?;
        let n = seeds.len();
        if n < 2 {
            return Some(ladder);
        }
        let mean = ladder.d_star;
        let sd =
            (seeds.iter().map(|s| (s.d_star - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        let half = t_quantile_975(n - 1) * sd / (n as f64).sqrt();
        Some(ScoreInterval {
            lo: ladder.lo.min(mean - half),
            hi: ladder.hi.max(mean + half),
            ..ladder
        })
    }
}

/// The 97.5th percentile of Student's t with `df` degrees of freedom: the
/// half-width of a two-sided 95% interval in standard errors (1.96 for a
/// large sample; 4.30 for three seeds). `df = 0` gives infinity.
pub fn t_quantile_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => TABLE[df - 1],
        31..=60 => 2.042 - (2.042 - 2.000) * (df - 30) as f64 / 30.0,
        61..=120 => 2.000 - (2.000 - 1.980) * (df - 60) as f64 / 60.0,
        _ => 1.960,
    }
}

impl fmt::Display for ScoreInterval {
    /// `5.20 [4.61, 5.83]`, or `≥ 20.00 [18.40, 20.00]` when censored.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}{:.2} [{:.2}, {:.2}]",
            self.censored.prefix(),
            self.d_star,
            self.lo,
            self.hi
        )
    }
}

/// The headline of `pedigree eval --json` for one terrain: what the
/// evolution stores. The JSON also carries each protocol's details (the
/// success curve, the saturating run) beside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TerrainEval {
    /// The terrain, as `kind:difficulty:seed`.
    pub terrain: String,
    /// d\* of the headline actions (the policy mean unless only sampled
    /// actions were scored).
    pub score: ScoreInterval,
    /// Which actions `score` is of: `mean` or `sampled`.
    pub actions: String,
    /// Treats per episode of the headline actions.
    pub treats_per_episode: f64,
    /// Mean episode return of the headline actions (none for saturate).
    #[serde(default)]
    pub mean_return: Option<f64>,
    /// Episodes behind `score`.
    pub episodes: u64,
    /// d\* with sampled actions, when the headline is the mean and both were scored.
    #[serde(default)]
    pub sampled: Option<ScoreInterval>,
}

/// The verdict on "A scores higher than B".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The intervals separate in the claimed direction.
    Shown,
    /// They overlap (or point the other way).
    NotShown,
}

impl Verdict {
    /// `shown` when `a` is shown above every one of `bs`.
    pub fn above_all(a: &ScoreInterval, bs: &[ScoreInterval]) -> Verdict {
        if !bs.is_empty() && bs.iter().all(|b| a.shown_above(b)) {
            Verdict::Shown
        } else {
            Verdict::NotShown
        }
    }

    /// The words a report prints.
    pub fn words(self) -> &'static str {
        match self {
            Verdict::Shown => "shown",
            Verdict::NotShown => "not shown",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(d: f64, lo: f64, hi: f64) -> ScoreInterval {
        ScoreInterval {
            d_star: d,
            lo,
            hi,
            censored: Censoring::None,
        }
    }

    #[test]
    fn the_interval_over_seeds_is_students_t_but_never_narrower_than_the_ladders() {
        // Three seeds at 4, 6 and 8 m, each ±0.3: sd 2, t(2) = 4.303, so
        // the half-width is 4.303 · 2 / √3 = 4.969.
        let seeds = [s(4.0, 3.7, 4.3), s(6.0, 5.7, 6.3), s(8.0, 7.7, 8.3)];
        let u = ScoreInterval::over_seeds(&seeds).unwrap();
        assert!((u.d_star - 6.0).abs() < 1e-12);
        assert!((u.lo - (6.0 - 4.969)).abs() < 1e-3, "{u}");
        assert!((u.hi - (6.0 + 4.969)).abs() < 1e-3, "{u}");
        // Seeds that agree keep the ladders' own (quadrature) interval.
        let same = [s(5.0, 4.0, 6.0); 3];
        assert_eq!(
            ScoreInterval::over_seeds(&same),
            ScoreInterval::mean_of(&same)
        );
        // One seed is its own interval; none is none.
        assert_eq!(ScoreInterval::over_seeds(&seeds[..1]), Some(seeds[0]));
        assert_eq!(ScoreInterval::over_seeds(&[]), None);
    }

    #[test]
    fn t_quantiles_fall_from_the_table_towards_the_normal() {
        assert_eq!(t_quantile_975(2), 4.303);
        assert_eq!(t_quantile_975(30), 2.042);
        assert!(t_quantile_975(0).is_infinite());
        let mut last = f64::INFINITY;
        for df in 1..200 {
            let t = t_quantile_975(df);
            assert!(t <= last && t >= 1.96, "df {df}: {t}");
            last = t;
        }
    }

    #[test]
    fn a_claim_is_shown_only_when_the_intervals_separate() {
        let child = s(6.0, 5.2, 6.8);
        let apart = s(4.0, 3.1, 5.0);
        let touching = s(4.4, 3.6, 5.2);
        let overlapping = s(5.0, 4.0, 5.9);
        assert!(child.shown_above(&apart));
        assert!(!child.shown_above(&touching), "equal ends do not separate");
        assert!(!child.shown_above(&overlapping));
        assert!(!apart.shown_above(&child), "the direction matters");
        assert_eq!(Verdict::above_all(&child, &[apart]), Verdict::Shown);
        assert_eq!(
            Verdict::above_all(&child, &[apart, overlapping]),
            Verdict::NotShown,
            "a child must be shown above both parents"
        );
        assert_eq!(Verdict::above_all(&child, &[]), Verdict::NotShown);
    }

    #[test]
    fn censoring_names_round_trip_and_match_serde() {
        for c in [Censoring::None, Censoring::Below, Censoring::Above] {
            assert_eq!(Censoring::from_name(c.name()), Some(c));
            assert_eq!(serde_name(c), c.name());
        }
        assert_eq!(Censoring::from_name("sideways"), None);
    }

    /// What serde writes for `c` (through TOML, which this crate has).
    fn serde_name(c: Censoring) -> String {
        #[derive(Serialize)]
        struct W {
            c: Censoring,
        }
        let t = toml::to_string(&W { c }).unwrap();
        t.trim()
            .trim_start_matches("c = ")
            .trim_matches('"')
            .to_string()
    }

    #[test]
    fn censored_scores_print_as_bounds() {
        let mut top = s(20.0, 18.5, 20.0);
        top.censored = Censoring::Above;
        assert_eq!(top.to_string(), "≥ 20.00 [18.50, 20.00]");
        let mut bottom = s(0.5, 0.5, 0.5);
        bottom.censored = Censoring::Below;
        assert_eq!(bottom.to_string(), "≤ 0.50 [0.50, 0.50]");
        assert_eq!(s(5.2, 4.61, 5.83).to_string(), "5.20 [4.61, 5.83]");
    }

    #[test]
    fn a_union_averages_points_and_adds_independent_errors_in_quadrature() {
        let u = ScoreInterval::mean_of(&[s(2.0, 1.0, 3.0), s(4.0, 3.0, 7.0)]).unwrap();
        assert_eq!(u.d_star, 3.0);
        assert!((u.lo - (3.0 - 2f64.sqrt() / 2.0)).abs() < 1e-12, "{u}");
        assert!((u.hi - (3.0 + 10f64.sqrt() / 2.0)).abs() < 1e-12, "{u}");
        // One score is its own union.
        let one = s(5.0, 4.0, 6.5);
        assert_eq!(ScoreInterval::mean_of(&[one]), Some(one));
        assert!(ScoreInterval::mean_of(&[]).is_none());
    }
}
