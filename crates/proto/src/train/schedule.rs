//! The BC/RL blend schedule (`[schedule]`): the weight of `L_BC` by
//! iteration.

use serde::{Deserialize, Serialize};

use crate::error::{check_range, FieldError};

/// The weight `w_i` of `L_BC` in `L = w_i·L_BC + (1 − w_i)·L_RL` at learner
/// iteration `i` (counted from 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum BlendSchedule {
    /// `w_i = λ^i` (the paper's BC decay rate λ).
    Exp {
        /// λ in (0, 1].
        lambda: f64,
    },
    /// `w_i = weight` (1 = pure BC, 0 = pure RL).
    Constant {
        /// The constant weight in [0, 1].
        weight: f64,
    },
    /// `w_i = 1` for `i < k`, then 0.
    Step {
        /// First iteration of pure RL.
        k: u64,
    },
    /// `w_i = 1 − i/k` until `k`, then 0.
    Linear {
        /// Iteration at which the weight reaches 0.
        k: u64,
    },
}

impl Default for BlendSchedule {
    fn default() -> Self {
        BlendSchedule::Constant { weight: 0.0 }
    }
}

impl BlendSchedule {
    /// `w_i`.
    pub fn weight(&self, i: u64) -> f64 {
        match *self {
            BlendSchedule::Exp { lambda } => lambda.powf(i as f64),
            BlendSchedule::Constant { weight } => weight,
            BlendSchedule::Step { k } => {
                if i < k {
                    1.0
                } else {
                    0.0
                }
            }
            BlendSchedule::Linear { k } => {
                if k == 0 || i >= k {
                    0.0
                } else {
                    1.0 - i as f64 / k as f64
                }
            }
        }
    }

    /// Whether any iteration gives BC a non-zero weight (so experts are needed).
    pub fn uses_bc(&self) -> bool {
        match *self {
            BlendSchedule::Exp { lambda } => lambda > 0.0,
            BlendSchedule::Constant { weight } => weight > 0.0,
            BlendSchedule::Step { k } | BlendSchedule::Linear { k } => k > 0,
        }
    }

    /// The transition point: the first iteration whose `w_i` is below 0.5
    /// (where RL takes over). `None` when BC never gives way (constant ≥ 0.5,
    /// or λ = 1); `Some(0)` for a schedule that starts below 0.5.
    pub fn transition(&self) -> Option<u64> {
        match *self {
            BlendSchedule::Exp { lambda } => {
                if lambda >= 1.0 {
                    None
                } else if lambda <= 0.0 {
                    Some(1)
                } else {
                    // λ^i < 0.5 ⇔ i > ln 0.5 / ln λ; step past float ties.
                    let bound = 0.5f64.ln() / lambda.ln();
                    let mut i = bound.floor().max(0.0) as u64;
                    while self.weight(i) >= 0.5 {
                        i += 1;
                    }
                    while i > 0 && self.weight(i - 1) < 0.5 {
                        i -= 1;
                    }
                    Some(i)
                }
            }
            BlendSchedule::Constant { weight } => (weight < 0.5).then_some(0),
            BlendSchedule::Step { k } => Some(k),
            // 1 − i/k < 0.5 ⇔ i > k/2.
            BlendSchedule::Linear { k } => Some(if k == 0 { 0 } else { k / 2 + 1 }),
        }
    }

    /// The `exp` schedule whose transition point is `iteration` (≥ 1):
    /// λ = 0.5^(1/(t − ½)) puts λ^(t−1) above one half and λ^t below.
    pub fn exp_with_transition(iteration: u64) -> BlendSchedule {
        let t = iteration.max(1) as f64;
        BlendSchedule::Exp {
            lambda: 0.5f64.powf(1.0 / (t - 0.5)),
        }
    }

    pub(super) fn validate(&self) -> Result<(), FieldError> {
        match *self {
            BlendSchedule::Exp { lambda } => check_range("schedule.lambda", lambda, 0.0, 1.0),
            BlendSchedule::Constant { weight } => check_range("schedule.weight", weight, 0.0, 1.0),
            BlendSchedule::Step { .. } | BlendSchedule::Linear { .. } => Ok(()),
        }
    }
}
