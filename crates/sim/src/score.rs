//! The d\* estimator: from single episodes started at fixed treat distances
//! (a *ladder* of rungs) to the distance fetched with probability ½, with a
//! 95% interval.
//!
//! PG-1 scores a policy by the distance its eq.-1 curriculum saturates at.
//! That walk rises while P(fetch | d) > ½ and falls below it, so it settles
//! at d\* = the crossing of the success curve with ½. Here the curve is a
//! logistic in d constrained to fall (a monotone curve with two
//! parameters), fitted by maximum likelihood to the rungs' success counts,
//! and d\* is where it crosses ½. With 5–10 episodes per rung a free
//! monotone fit (pool-adjacent-violators) jumped by metres on one rung's
//! noise; two parameters use every rung. Its interval comes from curves
//! refitted to rates drawn from each rung's posterior. Pure arithmetic: no
//! physics here.

use pedigree_proto::{Censoring, ScoreInterval};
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
}

impl EpisodeOutcome {
    /// At least one treat fetched: what the success curve counts.
    pub fn success(&self) -> bool {
        self.fetches > 0
    }
}

/// One rung of the fitted success curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RungPoint {
    /// Distance, m.
    pub distance: f64,
    /// Episodes started from it.
    pub episodes: u32,
    /// Episodes with at least one fetch.
    pub successes: u32,
    /// The monotone fit's P(fetch) there.
    pub fitted: f64,
}

/// d\* of one policy on one terrain, and what it was computed from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LadderScore {
    /// d\* with its 95% interval.
    pub score: ScoreInterval,
    /// The success curve, by rung.
    pub curve: Vec<RungPoint>,
    /// Treats per episode, over all rungs.
    pub treats_per_episode: f64,
    /// Mean episode return, over all rungs.
    pub mean_return: f64,
    /// Episodes run.
    pub episodes: u32,
}

/// A success curve `P(fetch | d) = 1 / (1 + exp(−(α + β·(d − centre)/scale)))`
/// with β ≤ 0: monotone non-increasing in d.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogisticCurve {
    alpha: f64,
    beta: f64,
    centre: f64,
    scale: f64,
}

impl LogisticCurve {
    /// P(fetch) at distance `d`.
    pub fn at(&self, d: f64) -> f64 {
        let eta = self.alpha + self.beta * (d - self.centre) / self.scale;
        1.0 / (1.0 + (-eta).exp())
    }

    /// The weighted maximum-likelihood fit to success rates `y` (in [0, 1])
    /// at `distances` with weights `w` (episodes), by Newton's method,
    /// constrained to β ≤ 0. Rates strictly inside (0, 1) keep the optimum
    /// finite.
    pub fn fit(distances: &[f64], y: &[f64], w: &[f64]) -> LogisticCurve {
        let total: f64 = w.iter().sum();
        let centre = distances.iter().zip(w).map(|(d, w)| d * w).sum::<f64>() / total;
        let var = distances
            .iter()
            .zip(w)
            .map(|(d, w)| w * (d - centre).powi(2))
            .sum::<f64>()
            / total;
        let scale = var.sqrt().max(1e-6);
        let x: Vec<f64> = distances.iter().map(|d| (d - centre) / scale).collect();
        let mean = y.iter().zip(w).map(|(y, w)| y * w).sum::<f64>() / total;
        let logit = |p: f64| (p / (1.0 - p)).ln();
        let mut curve = LogisticCurve {
            alpha: logit(mean.clamp(1e-6, 1.0 - 1e-6)),
            beta: 0.0,
            centre,
            scale,
        };
        let nll = |c: &LogisticCurve| -> f64 {
            x.iter()
                .zip(y)
                .zip(w)
                .map(|((&x, &y), &w)| {
                    let eta = c.alpha + c.beta * x;
                    // −[y·log p + (1−y)·log(1−p)] = log(1 + e^η) − y·η
                    w * (softplus(eta) - y * eta)
                })
                .sum()
        };
        for _ in 0..100 {
            let (mut g0, mut g1, mut h00, mut h01, mut h11) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for ((&x, &y), &w) in x.iter().zip(y).zip(w) {
                let p = 1.0 / (1.0 + (-(curve.alpha + curve.beta * x)).exp());
                let r = w * (y - p);
                let v = w * p * (1.0 - p) + 1e-12;
                g0 += r;
                g1 += r * x;
                h00 += v;
                h01 += v * x;
                h11 += v * x * x;
            }
            let det = h00 * h11 - h01 * h01;
            if det.abs() < 1e-18 {
                break;
            }
            let step = [(h11 * g0 - h01 * g1) / det, (h00 * g1 - h01 * g0) / det];
            // Damped Newton: halve the step until the likelihood does not get worse.
            let before = nll(&curve);
            let mut t = 1.0;
            let mut next = curve;
            for _ in 0..30 {
                next.alpha = curve.alpha + t * step[0];
                next.beta = (curve.beta + t * step[1]).min(0.0);
                if nll(&next) <= before + 1e-12 {
                    break;
                }
                t *= 0.5;
            }
            let moved = (next.alpha - curve.alpha).abs() + (next.beta - curve.beta).abs();
            curve = next;
            if moved < 1e-10 {
                break;
            }
        }
        curve
    }

    /// Where the curve crosses ½ within `[first, last]`, or the end it lies
    /// beyond, with its censoring.
    pub fn crossing(&self, first: f64, last: f64) -> (f64, Censoring) {
        if self.at(first) < 0.5 {
            return (first, Censoring::Below);
        }
        if self.at(last) >= 0.5 {
            return (last, Censoring::Above);
        }
        // α + β·(d − centre)/scale = 0, with β < 0 here.
        let d = self.centre - self.alpha * self.scale / self.beta;
        (d.clamp(first, last), Censoring::None)
    }
}

fn softplus(x: f64) -> f64 {
    if x > 30.0 {
        x
    } else {
        x.exp().ln_1p()
    }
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

/// d\* of `outcomes` (one episode per env, several envs per rung) with a 95%
/// interval from `resamples` draws of the success curve (each rung's rate
/// from its posterior, then the monotone logistic refitted), seeded by
/// `seed`. `None` when there are no outcomes.
pub fn ladder_score(
    outcomes: &[EpisodeOutcome],
    resamples: usize,
    seed: u64,
) -> Option<LadderScore> {
    if outcomes.is_empty() {
        return None;
    }
    let rungs = tally(outcomes);
    let d: Vec<f64> = rungs.iter().map(|r| r.0).collect();
    let w: Vec<f64> = rungs.iter().map(|r| r.1 as f64).collect();
    let (first, last) = (d[0], d[d.len() - 1]);
    // The point estimate fits each rung's posterior mean (s + ½)/(n + 1):
    // never exactly 0 or 1, so the fit stays finite when the rungs separate.
    let y: Vec<f64> = rungs
        .iter()
        .map(|r| (r.2 as f64 + 0.5) / (r.1 as f64 + 1.0))
        .collect();
    let curve = LogisticCurve::fit(&d, &y, &w);
    let (d_star, censored) = curve.crossing(first, last);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Each rung's P(fetch) is drawn from its Jeffreys posterior
    // Beta(s + ½, f + ½): five fetches in five episodes do not make a rung
    // certain, and with rungs a metre or more apart a plain bootstrap
    // collapses to nothing between two clean rungs.
    let posteriors: Vec<Beta<f64>> = rungs
        .iter()
        .map(|r| {
            Beta::new(r.2 as f64 + 0.5, (r.1 - r.2) as f64 + 0.5).expect("positive parameters")
        })
        .collect();
    let mut draws = Vec::with_capacity(resamples);
    let mut p = vec![0.0; rungs.len()];
    for _ in 0..resamples {
        for (x, post) in p.iter_mut().zip(&posteriors) {
            *x = post.sample(&mut rng).clamp(1e-6, 1.0 - 1e-6);
        }
        draws.push(LogisticCurve::fit(&d, &p, &w).crossing(first, last).0);
    }
    let (lo, hi) = if draws.is_empty() {
        (d_star, d_star)
    } else {
        draws.sort_by(f64::total_cmp);
        (quantile(&draws, 0.025), quantile(&draws, 0.975))
    };
    let n = outcomes.len() as f64;
    Some(LadderScore {
        score: ScoreInterval {
            d_star,
            lo: lo.min(d_star),
            hi: hi.max(d_star),
            censored,
        },
        curve: rungs
            .iter()
            .map(|&(distance, episodes, successes)| RungPoint {
                distance,
                episodes,
                successes,
                fitted: curve.at(distance),
            })
            .collect(),
        treats_per_episode: outcomes.iter().map(|o| o.fetches as f64).sum::<f64>() / n,
        mean_return: outcomes.iter().map(|o| o.episode_return as f64).sum::<f64>() / n,
        episodes: outcomes.len() as u32,
    })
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
    draws.sort_by(f64::total_cmp);
    let (lo, hi) = if draws.is_empty() {
        (d_star, d_star)
    } else {
        (quantile(&draws, 0.025), quantile(&draws, 0.975))
    };
    Some(ScoreInterval {
        d_star,
        lo: lo.min(d_star),
        hi: hi.max(d_star),
        censored: Censoring::None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn the_logistic_fit_recovers_a_known_curve_and_stays_monotone() {
        let d: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let truth = logistic(4.0, 1.0);
        let y: Vec<f64> = d.iter().map(|&x| truth(x)).collect();
        let fit = LogisticCurve::fit(&d, &y, &[10.0; 10]);
        for &x in &d {
            assert!((fit.at(x) - truth(x)).abs() < 1e-6, "at {x}");
        }
        let (c, censored) = fit.crossing(0.0, 9.0);
        assert!((c - 4.0).abs() < 1e-6 && censored == Censoring::None, "{c}");
        // Rising data cannot make a rising curve: β is held at 0.
        let rising = LogisticCurve::fit(&[1.0, 2.0, 3.0], &[0.1, 0.5, 0.9], &[5.0; 3]);
        assert!((rising.at(1.0) - rising.at(3.0)).abs() < 1e-9);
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
