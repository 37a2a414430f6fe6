//! The d\* estimator: from single episodes started at fixed treat distances
//! (a *ladder* of rungs) to the distance fetched with probability ½, with a
//! 95% interval.
//!
//! PG-1 scores a policy by the distance its eq.-1 curriculum saturates at.
//! That walk rises while P(fetch | d) > ½ and falls below it, so it settles
//! at d\* = the crossing of the success curve with ½. Here the curve is fitted
//! as the monotone (non-increasing) least-squares curve through the rungs'
//! success rates (pool-adjacent-violators), and d\* is where the fitted
//! curve, joined linearly between rungs, crosses ½. Its interval comes from
//! curves drawn from each rung's posterior and made monotone the same way.
//!
//! Real success curves are a plateau below 1 (the policy falls or misses at
//! any distance now and then) ending in a cliff where its reach ends. A
//! two-parameter logistic cannot bend that way: on a flat specialist
//! (ladder to 20 m) it put d\* at 5.3 m where the saturating curriculum
//! settled at 9.3 m; the free monotone fit gave 8.6 m. Pure arithmetic: no physics here.

use pedigree_proto::eval::{LadderScore, RungPoint};
use pedigree_proto::{Censoring, EpisodeEnd, EpisodeEnds, ScoreInterval};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Beta, Distribution};
use serde::{Deserialize, Serialize};

/// What one env did in its one episode from a rung.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// The rung: the first treat's distance, m.
    pub distance: f32,
    /// Treats fetched in the episode.
    pub fetches: u32,
    /// The episode's return.
    pub episode_return: f32,
    /// Policy steps it lasted.
    pub steps: u32,
    /// Why it ended (`None` for outcomes made up without an env).
    #[serde(default)]
    pub end: Option<EpisodeEnd>,
}

impl EpisodeOutcome {
    /// At least one treat fetched: what the success curve counts.
    pub fn success(&self) -> bool {
        self.fetches > 0
    }
}

/// The non-increasing least-squares fit of `y` with weights `w`
/// (pool-adjacent-violators).
pub fn fit_non_increasing(y: &[f64], w: &[f64]) -> Vec<f64> {
    assert_eq!(y.len(), w.len());
    // Blocks of (mean, weight, length), merged while a later block is higher.
    let mut blocks: Vec<(f64, f64, usize)> = Vec::with_capacity(y.len());
    for (&v, &wt) in y.iter().zip(w) {
        blocks.push((v, wt, 1));
        while blocks.len() > 1 {
            let (m2, w2, n2) = blocks[blocks.len() - 1];
            let (m1, w1, n1) = blocks[blocks.len() - 2];
            if m2 <= m1 {
                break;
            }
            blocks.truncate(blocks.len() - 2);
            let wt = w1 + w2;
            let mean = if wt > 0.0 {
                (m1 * w1 + m2 * w2) / wt
            } else {
                0.5 * (m1 + m2)
            };
            blocks.push((mean, wt, n1 + n2));
        }
    }
    blocks
        .into_iter()
        .flat_map(|(m, _, n)| std::iter::repeat_n(m, n))
        .collect()
}

/// Where a non-increasing curve `p` over increasing `distances` crosses ½,
/// joining rungs linearly. Below the first rung or beyond the last, the end
/// rung is returned with its censoring.
pub fn crossing(distances: &[f64], p: &[f64]) -> (f64, Censoring) {
    assert!(!distances.is_empty() && distances.len() == p.len());
    if p[0] < 0.5 {
        return (distances[0], Censoring::Below);
    }
    for k in 1..p.len() {
        if p[k] < 0.5 {
            let (d0, d1, p0, p1) = (distances[k - 1], distances[k], p[k - 1], p[k]);
            let t = (p0 - 0.5) / (p0 - p1);
            return (d0 + t * (d1 - d0), Censoring::None);
        }
    }
    (distances[distances.len() - 1], Censoring::Above)
}

/// Successes and trials per rung, rungs in increasing distance.
fn tally(outcomes: &[EpisodeOutcome]) -> Vec<(f64, u32, u32)> {
    let mut rungs: Vec<(f64, u32, u32)> = Vec::new();
    let mut sorted: Vec<&EpisodeOutcome> = outcomes.iter().collect();
    sorted.sort_by(|a, b| a.distance.total_cmp(&b.distance));
    for o in sorted {
        let d = o.distance as f64;
        match rungs.last_mut() {
            Some(last) if last.0 == d => {
                last.1 += 1;
                last.2 += o.success() as u32;
            }
            _ => rungs.push((d, 1, o.success() as u32)),
        }
    }
    rungs
}

fn point_estimate(rungs: &[(f64, u32, u32)]) -> (f64, Censoring, Vec<f64>) {
    let d: Vec<f64> = rungs.iter().map(|r| r.0).collect();
    let y: Vec<f64> = rungs.iter().map(|r| r.2 as f64 / r.1 as f64).collect();
    let w: Vec<f64> = rungs.iter().map(|r| r.1 as f64).collect();
    let fit = fit_non_increasing(&y, &w);
    let (x, c) = crossing(&d, &fit);
    (x, c, fit)
}

/// d\* of `outcomes` (one episode per env, several envs per rung) with a 95%
/// interval from `resamples` draws of the success curve (each rung from its
/// posterior, then made monotone), seeded by `seed`. `None` when there are
/// no outcomes.
pub fn ladder_score(
    outcomes: &[EpisodeOutcome],
    resamples: usize,
    seed: u64,
) -> Option<LadderScore> {
    if outcomes.is_empty() {
        return None;
    }
    let rungs = tally(outcomes);
    let (d_star, censored, fit) = point_estimate(&rungs);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draws = Vec::with_capacity(resamples);
    let d: Vec<f64> = rungs.iter().map(|r| r.0).collect();
    let w: Vec<f64> = rungs.iter().map(|r| r.1 as f64).collect();
    // Each rung's P(fetch) is drawn from its Jeffreys posterior
    // Beta(s + ½, f + ½) rather than resampled around p̂: five fetches in
    // five episodes do not make a rung certain, and with rungs a metre or
    // more apart a plain bootstrap collapses to nothing between two clean
    // rungs and misses the truth there.
    let posteriors: Vec<Beta<f64>> = rungs
        .iter()
        .map(|r| {
            Beta::new(r.2 as f64 + 0.5, (r.1 - r.2) as f64 + 0.5).expect("positive parameters")
        })
        .collect();
    let mut p = vec![0.0; rungs.len()];
    for _ in 0..resamples {
        for (x, post) in p.iter_mut().zip(&posteriors) {
            *x = post.sample(&mut rng);
        }
        draws.push(crossing(&d, &fit_non_increasing(&p, &w)).0);
    }
    let n = outcomes.len() as f64;
    Some(LadderScore {
        score: interval_of(d_star, censored, draws),
        curve: rungs
            .iter()
            .zip(fit)
            .map(|(&(distance, episodes, successes), fitted)| RungPoint {
                distance,
                episodes,
                successes,
                fitted,
            })
            .collect(),
        treats_per_episode: outcomes.iter().map(|o| o.fetches as f64).sum::<f64>() / n,
        mean_return: outcomes
            .iter()
            .map(|o| o.episode_return as f64)
            .sum::<f64>()
            / n,
        episodes: outcomes.len() as u32,
        ends: {
            let mut ends = EpisodeEnds::default();
            for end in outcomes.iter().filter_map(|o| o.end) {
                ends.count(end);
            }
            ends
        },
    })
}

/// The median of `values` (sorted in place), the mean of the middle two
/// for an even count, NaN for none: the training curriculum's median `d`,
/// as the learner's metrics and [`crate::VecEnv::terrain_scores`] report it.
pub fn median_f32(values: &mut [f32]) -> f32 {
    values.sort_by(f32::total_cmp);
    let n = values.len();
    match n {
        0 => f32::NAN,
        _ if n % 2 == 1 => values[n / 2],
        _ => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}

/// The `q` quantile of sorted `x`, interpolating linearly.
pub fn quantile(x: &[f64], q: f64) -> f64 {
    let pos = q.clamp(0.0, 1.0) * (x.len() - 1) as f64;
    let (i, t) = (pos.floor() as usize, pos.fract());
    if i + 1 < x.len() {
        x[i] + t * (x[i + 1] - x[i])
    } else {
        x[i]
    }
}

/// The median of `values` with a 95% percentile bootstrap interval over
/// `resamples` resamples: the saturate protocol's score (one value per env).
pub fn median_with_interval(values: &[f64], resamples: usize, seed: u64) -> Option<ScoreInterval> {
    if values.is_empty() {
        return None;
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        quantile(v, 0.5)
    };
    let d_star = median(&mut values.to_vec());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draws = Vec::with_capacity(resamples);
    let mut sample = vec![0.0; values.len()];
    for _ in 0..resamples {
        for s in sample.iter_mut() {
            *s = values[rng.random_range(0..values.len())];
        }
        draws.push(median(&mut sample));
    }
    Some(interval_of(d_star, Censoring::None, draws))
}

/// `d_star` with the 95% percentile interval of `draws` (widened to hold
/// `d_star`; no draws: the point itself).
fn interval_of(d_star: f64, censored: Censoring, mut draws: Vec<f64>) -> ScoreInterval {
    let (lo, hi) = if draws.is_empty() {
        (d_star, d_star)
    } else {
        draws.sort_by(f64::total_cmp);
        (quantile(&draws, 0.025), quantile(&draws, 0.975))
    };
    ScoreInterval {
        d_star,
        lo: lo.min(d_star),
        hi: hi.max(d_star),
        censored,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_f32_takes_the_middle_or_the_mean_of_the_middle_two() {
        assert_eq!(median_f32(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median_f32(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median_f32(&mut [7.5]), 7.5);
        assert!(median_f32(&mut []).is_nan());
    }

    /// Outcomes of `per_rung` episodes at each rung, drawn from the success
    /// curve `p(d)`.
    fn synthetic(
        rungs: &[f32],
        per_rung: usize,
        p: impl Fn(f64) -> f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<EpisodeOutcome> {
        let mut out = Vec::new();
        for &d in rungs {
            for _ in 0..per_rung {
                let hit = rng.random::<f64>() < p(d as f64);
                out.push(EpisodeOutcome {
                    distance: d,
                    fetches: hit as u32,
                    episode_return: 0.0,
                    steps: 1,
                    end: None,
                });
            }
        }
        out
    }

    fn ladder(lo: f32, hi: f32, n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| lo + (hi - lo) * i as f32 / (n - 1) as f32)
            .collect()
    }

    fn logistic(d_star: f64, width: f64) -> impl Fn(f64) -> f64 {
        move |d| 1.0 / (1.0 + ((d - d_star) / width).exp())
    }

    #[test]
    fn pool_adjacent_violators_gives_the_monotone_least_squares_fit() {
        let fit = fit_non_increasing(&[1.0, 0.5, 0.75, 0.0], &[1.0, 1.0, 1.0, 1.0]);
        assert_eq!(fit, vec![1.0, 0.625, 0.625, 0.0]);
        let weighted = fit_non_increasing(&[0.2, 0.8], &[3.0, 1.0]);
        assert!((weighted[0] - 0.35).abs() < 1e-12 && weighted[0] == weighted[1]);
        let already = [0.9, 0.9, 0.4, 0.1];
        assert_eq!(fit_non_increasing(&already, &[1.0; 4]), already.to_vec());
    }

    #[test]
    fn the_crossing_is_interpolated_between_rungs() {
        let (d, c) = crossing(&[1.0, 2.0, 3.0], &[1.0, 0.75, 0.25]);
        assert_eq!(c, Censoring::None);
        assert!((d - 2.5).abs() < 1e-12, "{d}");
    }

    #[test]
    fn a_known_success_curve_gives_its_d_star() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let rungs = ladder(0.5, 16.0, 32);
        let outcomes = synthetic(&rungs, 40, logistic(6.0, 0.8), &mut rng);
        let s = ladder_score(&outcomes, 400, 7).unwrap();
        assert_eq!(s.score.censored, Censoring::None);
        assert!((s.score.d_star - 6.0).abs() < 0.4, "{}", s.score);
        assert!(s.score.lo <= 6.0 && 6.0 <= s.score.hi, "{}", s.score);
        assert!(s.score.hi - s.score.lo < 1.5, "{}", s.score);
        assert_eq!(s.episodes, 32 * 40);
        assert!(s.curve.windows(2).all(|w| w[0].fitted >= w[1].fitted));
    }

    #[test]
    fn never_fetching_is_censored_below_and_always_fetching_above() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let rungs = ladder(0.5, 16.0, 12);
        let never = ladder_score(&synthetic(&rungs, 6, |_| 0.0, &mut rng), 200, 1).unwrap();
        assert_eq!(never.score.censored, Censoring::Below);
        assert_eq!((never.score.d_star, never.score.hi), (0.5, 0.5));
        assert_eq!(never.treats_per_episode, 0.0);
        let always = ladder_score(&synthetic(&rungs, 6, |_| 1.0, &mut rng), 200, 1).unwrap();
        assert_eq!(always.score.censored, Censoring::Above);
        assert_eq!((always.score.d_star, always.score.lo), (16.0, 16.0));
        assert!(always.score.to_string().starts_with("≥ 16.00"));
    }

    #[test]
    fn the_interval_covers_the_true_d_star_about_95_percent_of_the_time() {
        // 200 independent ladders of the default shape (16 rungs × 5 envs)
        // on curves of different steepness and position.
        let rungs = ladder(0.5, 20.0, 16);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut covered, trials) = (0, 200);
        for trial in 0..trials {
            let truth = 3.0 + 12.0 * rng.random::<f64>();
            let width = 0.5 + 1.5 * rng.random::<f64>();
            let outcomes = synthetic(&rungs, 5, logistic(truth, width), &mut rng);
            let s = ladder_score(&outcomes, 300, trial).unwrap();
            covered += (s.score.lo <= truth && truth <= s.score.hi) as u32;
        }
        let rate = covered as f64 / trials as f64;
        assert!(rate >= 0.85, "coverage {rate}");
    }

    #[test]
    fn the_same_outcomes_and_seed_give_the_same_interval() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let o = synthetic(&ladder(0.5, 10.0, 8), 5, logistic(4.0, 1.0), &mut rng);
        assert_eq!(ladder_score(&o, 100, 9), ladder_score(&o, 100, 9));
        assert!(ladder_score(&[], 100, 9).is_none());
    }

    #[test]
    fn the_median_interval_covers_the_sample_median() {
        let v: Vec<f64> = (0..31).map(|i| i as f64 * 0.5).collect();
        let s = median_with_interval(&v, 500, 1).unwrap();
        assert_eq!(s.d_star, 7.5);
        assert!(
            s.lo < 7.5 && s.hi > 7.5 && s.lo >= 0.0 && s.hi <= 15.0,
            "{s}"
        );
    }
}
