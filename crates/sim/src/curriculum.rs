//! The treat curriculum of PG-1 eq. 1, as plain state and two events.

use pedigree_proto::CurriculumConfig;

/// One env's curriculum: the current treat distance `d` and the treats
/// fetched in the running episode.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Curriculum {
    d: f32,
    fetched_this_episode: u32,
    /// Spawn distance of the farthest treat fetched in this episode, m (0
    /// before any fetch).
    farthest_this_episode: f32,
    d_min: f32,
    d_max: f32,
    delta: f32,
}

impl Curriculum {
    /// A curriculum at `d_init`.
    pub fn new(cfg: &CurriculumConfig) -> Self {
        Curriculum {
            d: cfg.d_init,
            fetched_this_episode: 0,
            farthest_this_episode: 0.0,
            d_min: cfg.d_min,
            d_max: cfg.d_max,
            delta: cfg.delta,
        }
    }

    /// The current distance: where the next treat spawns from the pup.
    pub fn distance(&self) -> f32 {
        self.d
    }

    /// Treats fetched so far in this episode.
    pub fn fetched_this_episode(&self) -> u32 {
        self.fetched_this_episode
    }

    /// How far away the farthest treat fetched in this episode had spawned,
    /// m; 0 before any fetch.
    pub fn farthest_this_episode(&self) -> f32 {
        self.farthest_this_episode
    }

    /// A treat was fetched: `d ← min(d_max, d + Δ)`. Returns the distance
    /// at which the next treat spawns.
    pub fn on_fetch(&mut self) -> f32 {
        self.fetched_this_episode += 1;
        self.farthest_this_episode = self.farthest_this_episode.max(self.d);
        self.d = (self.d + self.delta).min(self.d_max);
        self.d
    }

    /// Sets `d` (clamped to `[d_min, d_max]`), as when restoring a checkpoint.
    pub fn set_distance(&mut self, d: f32) {
        self.d = d.clamp(self.d_min, self.d_max);
    }

    /// The episode ended: without a fetch, `d ← max(d_min, d − Δ)`.
    /// Returns the treats fetched in the episode that ended.
    pub fn on_episode_end(&mut self) -> u32 {
        if self.fetched_this_episode == 0 {
            self.d = (self.d - self.delta).max(self.d_min);
        }
        self.farthest_this_episode = 0.0;
        std::mem::take(&mut self.fetched_this_episode)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> CurriculumConfig {
        CurriculumConfig {
            d_init: 1.0,
            d_min: 0.5,
            d_max: 2.0,
            delta: 0.5,
            ..CurriculumConfig::default()
        }
    }

    #[test]
    fn fetch_grows_and_caps_at_d_max() {
        let mut c = Curriculum::new(&cfg());
        assert_eq!(c.on_fetch(), 1.5);
        assert_eq!(c.on_fetch(), 2.0);
        assert_eq!(c.on_fetch(), 2.0);
        assert_eq!(
            c.farthest_this_episode(),
            2.0,
            "the third treat spawned at the cap"
        );
        assert_eq!(c.on_episode_end(), 3);
        assert_eq!(
            c.farthest_this_episode(),
            0.0,
            "a new episode has fetched nothing"
        );
        assert_eq!(c.distance(), 2.0, "an episode with fetches keeps d");
    }

    #[test]
    fn miss_shrinks_and_floors_at_d_min() {
        let mut c = Curriculum::new(&cfg());
        assert_eq!(c.on_episode_end(), 0);
        assert_eq!(c.distance(), 0.5);
        c.on_episode_end();
        assert_eq!(c.distance(), 0.5);
    }
}
