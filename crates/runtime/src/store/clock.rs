//! Where the store reads the time.

use std::time::{SystemTime, UNIX_EPOCH};

/// Where a store (and the manager over it) reads the time: every lease's
/// age and every timestamp it writes. Tests drive a [`ManualClock`].
pub trait Clock: Send + Sync + std::fmt::Debug {
    /// Seconds since the Unix epoch.
    fn now(&self) -> f64;
}

/// The system's clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> f64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0)
    }
}

/// A clock that moves only when told to.
#[derive(Debug, Default)]
pub struct ManualClock {
    t: std::sync::Mutex<f64>,
}

impl ManualClock {
    /// A clock standing at `t` s.
    pub fn new(t: f64) -> ManualClock {
        ManualClock {
            t: std::sync::Mutex::new(t),
        }
    }

    /// Moves the clock `s` seconds on.
    pub fn advance(&self, s: f64) {
        *self.t.lock().unwrap_or_else(|e| e.into_inner()) += s;
    }
}

impl Clock for ManualClock {
    fn now(&self) -> f64 {
        *self.t.lock().unwrap_or_else(|e| e.into_inner())
    }
}
