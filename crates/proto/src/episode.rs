//! Why episodes end: the causes every consumer names (`pedigree eval`'s
//! table and JSON, the obs wire's `ended` section, `metrics.csv`'s
//! `episode/ended/<cause>` columns), and the window of recent ends those
//! columns report.

use std::collections::VecDeque;

/// Why an episode ended. When several terminations hold at once, the first
/// of this order is the one named.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEnd {
    /// The time limit: a truncation, not a termination.
    TimeLimit,
    /// The base fell into a pit, more than 0.5 m below the ground under it.
    Fell,
    /// The base left the map.
    OffMap,
    /// The base tilted past `task.max_tilt_deg`.
    Tilt,
    /// The base touched the ground.
    BaseContact,
    /// A knee came within `task.min_link_height` of the ground.
    Knee,
    /// The state went non-finite; the env was reset.
    NonFinite,
}

/// How many episodes ended for each [`EpisodeEnd`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeEnds {
    /// Ran to the time limit.
    pub time_limit: u32,
    /// Fell into a pit.
    pub fell: u32,
    /// Left the map.
    pub off_map: u32,
    /// Tilted too far.
    pub tilt: u32,
    /// The base touched the ground.
    pub base_contact: u32,
    /// A knee came down.
    pub knee: u32,
    /// Went non-finite.
    pub non_finite: u32,
}

impl EpisodeEnd {
    /// Every cause, in the order of the enum.
    pub const ALL: [EpisodeEnd; 7] = [
        EpisodeEnd::TimeLimit,
        EpisodeEnd::Fell,
        EpisodeEnd::OffMap,
        EpisodeEnd::Tilt,
        EpisodeEnd::BaseContact,
        EpisodeEnd::Knee,
        EpisodeEnd::NonFinite,
    ];

    /// The name the JSON and the Python package use, e.g. `"base_contact"`.
    pub fn name(self) -> &'static str {
        match self {
            EpisodeEnd::TimeLimit => "time_limit",
            EpisodeEnd::Fell => "fell",
            EpisodeEnd::OffMap => "off_map",
            EpisodeEnd::Tilt => "tilt",
            EpisodeEnd::BaseContact => "base_contact",
            EpisodeEnd::Knee => "knee",
            EpisodeEnd::NonFinite => "non_finite",
        }
    }
}

impl EpisodeEnds {
    /// How many ended by `end`.
    pub fn of(&self, end: EpisodeEnd) -> u32 {
        let mut copy = *self;
        *copy.slot(end)
    }

    /// Adds `other`'s counts to these.
    pub fn add(&mut self, other: &EpisodeEnds) {
        for end in EpisodeEnd::ALL {
            *self.slot(end) += other.of(end);
        }
    }

    fn slot(&mut self, end: EpisodeEnd) -> &mut u32 {
        match end {
            EpisodeEnd::TimeLimit => &mut self.time_limit,
            EpisodeEnd::Fell => &mut self.fell,
            EpisodeEnd::OffMap => &mut self.off_map,
            EpisodeEnd::Tilt => &mut self.tilt,
            EpisodeEnd::BaseContact => &mut self.base_contact,
            EpisodeEnd::Knee => &mut self.knee,
            EpisodeEnd::NonFinite => &mut self.non_finite,
        }
    }

    /// Counts one episode that ended by `end`.
    pub fn count(&mut self, end: EpisodeEnd) {
        *self.slot(end) += 1;
    }

    /// The counts with their names, in [`EpisodeEnd`]'s order.
    pub fn by_name(&self) -> [(&'static str, u32); 7] {
        [
            ("time limit", self.time_limit),
            ("fell", self.fell),
            ("off map", self.off_map),
            ("tilt", self.tilt),
            ("base contact", self.base_contact),
            ("knee", self.knee),
            ("non-finite", self.non_finite),
        ]
    }
}

impl std::fmt::Display for EpisodeEnds {
    /// The causes that occurred, e.g. `time limit 12, tilt 30`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = self
            .by_name()
            .iter()
            .filter(|(_, n)| *n > 0)
            .map(|(name, n)| format!("{name} {n}"))
            .collect();
        if parts.is_empty() {
            write!(f, "none")
        } else {
            write!(f, "{}", parts.join(", "))
        }
    }
}

impl EpisodeEnd {
    /// The byte the obs wire's `ended` section carries for this cause:
    /// its place in [`EpisodeEnd::ALL`] plus one (0 is an episode that goes
    /// on).
    pub fn wire_code(self) -> u8 {
        EpisodeEnd::ALL
            .iter()
            .position(|&e| e == self)
            .expect("ALL holds every cause") as u8
            + 1
    }

    /// Reads an `ended` byte: `Ok(None)` for an episode that goes on, an
    /// error naming the byte when it is no cause.
    pub fn from_wire_code(code: u8) -> Result<Option<EpisodeEnd>, String> {
        match code {
            0 => Ok(None),
            k => EpisodeEnd::ALL
                .get(k as usize - 1)
                .map(|&e| Some(e))
                .ok_or_else(|| {
                    format!(
                        "episode end code {k}, at most {} (one per cause)",
                        EpisodeEnd::ALL.len()
                    )
                }),
        }
    }
}

/// Why the last [`RecentEnds::WINDOW`] episodes ended: the window of the
/// runner's mean return and length, as `metrics.csv` reports it.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RecentEnds {
    /// Oldest first.
    ends: VecDeque<EpisodeEnd>,
}

impl RecentEnds {
    /// How many of the last episodes the window holds.
    pub const WINDOW: usize = 100;

    /// Adds `ends`' episodes, in [`EpisodeEnd::ALL`]'s order (a step's
    /// episodes all ended at once), dropping the oldest beyond the window.
    pub fn remember(&mut self, ends: &EpisodeEnds) {
        for end in EpisodeEnd::ALL {
            for _ in 0..ends.of(end) {
                self.push(end);
            }
        }
    }

    /// Adds one episode that ended by `end`.
    pub fn push(&mut self, end: EpisodeEnd) {
        if self.ends.len() == Self::WINDOW {
            self.ends.pop_front();
        }
        self.ends.push_back(end);
    }

    /// `episode/ended/<cause>` for every cause: the fraction of the window's
    /// episodes that ended by it. Every cause has its column from the first
    /// row on (the first row fixes a CSV's columns), NaN before any episode
    /// has ended.
    pub fn metrics(&self) -> Vec<(String, f64)> {
        let mut counts = EpisodeEnds::default();
        for &end in &self.ends {
            counts.count(end);
        }
        EpisodeEnd::ALL
            .iter()
            .map(|&end| {
                (
                    format!("episode/ended/{}", end.name()),
                    counts.of(end) as f64 / self.ends.len() as f64,
                )
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_cause_has_one_wire_code_and_bad_codes_are_named() {
        for end in EpisodeEnd::ALL {
            assert_eq!(EpisodeEnd::from_wire_code(end.wire_code()), Ok(Some(end)));
        }
        assert_eq!(EpisodeEnd::from_wire_code(0), Ok(None));
        let err = EpisodeEnd::from_wire_code(8).unwrap_err();
        assert!(err.contains("code 8, at most 7"), "{err}");
        assert!(EpisodeEnd::from_wire_code(255).is_err());
    }

    #[test]
    fn the_window_keeps_the_last_hundred_ends() {
        let fraction = |r: &RecentEnds, name: &str| {
            r.metrics()
                .into_iter()
                .find(|(k, _)| k == &format!("episode/ended/{name}"))
                .unwrap()
                .1
        };
        let mut r = RecentEnds::default();
        assert_eq!(r.metrics().len(), EpisodeEnd::ALL.len());
        assert!(r.metrics().iter().all(|(_, v)| v.is_nan()));
        let mut step = EpisodeEnds::default();
        step.count(EpisodeEnd::Tilt);
        step.count(EpisodeEnd::Tilt);
        step.count(EpisodeEnd::TimeLimit);
        r.remember(&step);
        assert_eq!(fraction(&r, "tilt"), 2.0 / 3.0);
        assert_eq!(fraction(&r, "time_limit"), 1.0 / 3.0);
        for _ in 0..RecentEnds::WINDOW {
            r.push(EpisodeEnd::BaseContact);
        }
        assert_eq!(fraction(&r, "base_contact"), 1.0);
        assert_eq!(fraction(&r, "tilt"), 0.0);
        let sum: f64 = r.metrics().iter().map(|(_, v)| v).sum();
        assert_eq!(sum, 1.0);
    }
}
