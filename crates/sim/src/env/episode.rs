//! A pup's episodes: resets, restarts, snapshots, terrain levels and the
//! treats.

use super::*;

impl PupEnv {
    /// Starts a new episode: robot in its default stance at the centre with
    /// a random heading, and a treat at the curriculum distance.
    pub fn reset(&mut self, world: &mut PhysicsWorld) {
        self.reset_episode(world);
    }

    /// The env rebuilt with `seed` in `slot` of `world` (a fresh world:
    /// rapier keeps solver and contact caches across a reset, so only a new
    /// world is a function of the seed), on this one's level, keeping the
    /// curriculum distance and the counters, on a fresh episode: after a
    /// restart an env's future depends only on the seeds, the order the
    /// world's pups were made in and [`PupEnv::snapshot`], which is what
    /// makes a resumed training run exact.
    pub fn restarted_in(
        &self,
        world: &mut PhysicsWorld,
        slot: usize,
        alone: bool,
        seed: u64,
    ) -> PupEnv {
        let mut env = PupEnv::new_in(
            world,
            slot,
            alone,
            self.cfg.clone(),
            self.model.clone(),
            self.terrain.clone(),
            self.level,
            seed,
        );
        env.restore(world, &self.snapshot());
        env.reset_episode(world);
        env
    }

    /// What outlives episodes: the curriculum distance, the terrain level
    /// and the counters.
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            distance: self.curriculum.distance(),
            stats: self.stats,
            level: self.level as u32,
        }
    }

    /// Restores a [`PupEnv::snapshot`]; the distance takes effect at the
    /// next episode, a different level at once (a new world on its map and
    /// a new episode).
    pub fn restore(&mut self, world: &mut PhysicsWorld, s: &EnvSnapshot) {
        self.curriculum.set_distance(s.distance);
        self.stats = s.stats;
        let level = (s.level as usize).min(self.terrain.levels.len() - 1);
        if level != self.level {
            self.move_to_level(world, level, s.distance);
        }
    }

    /// Rebuilds the pup on `level`'s map and starts a new episode with the
    /// treat at `distance`, keeping the random stream and the counters. The
    /// pup is made anew rather than given a swapped collider: alone, in a
    /// fresh world, so that its future is the same whether it reached the
    /// level by playing or by a restart from a snapshot; in a shared world,
    /// taken out and made again in its slot (the others' physics goes on).
    pub(super) fn move_to_level(&mut self, world: &mut PhysicsWorld, level: usize, distance: f32) {
        let snapshot = EnvSnapshot {
            level: level as u32,
            distance,
            ..self.snapshot()
        };
        let rng = self.rng.clone();
        if self.alone {
            *world = new_world(&self.cfg);
        } else {
            self.remove_from(world);
        }
        *self = PupEnv::new_in(
            world,
            self.slot,
            self.alone,
            self.cfg.clone(),
            self.model.clone(),
            self.terrain.clone(),
            level,
            0,
        );
        self.rng = rng;
        self.restore(world, &snapshot);
        self.reset_episode(world);
    }

    /// The level after an episode whose farthest fetched treat had spawned
    /// `farthest` m away (0: none), under `task.terrain_levels`.
    pub(super) fn next_level(&self, farthest: f32) -> usize {
        let levels = &self.cfg.task.terrain_levels;
        let top = self.terrain.levels.len() - 1;
        if top == 0 {
            self.level
        } else if farthest >= levels.promote_distance {
            (self.level + 1).min(top)
        } else if farthest < levels.demote_distance {
            self.level.saturating_sub(1)
        } else {
            self.level
        }
    }

    pub(super) fn reset_episode(&mut self, world: &mut PhysicsWorld) {
        let yaw = self
            .rng
            .random_range(-std::f32::consts::PI..std::f32::consts::PI);
        // Stand above the highest ground under the footprint.
        let mut ground = f32::NEG_INFINITY;
        for dx in [-0.3, 0.0, 0.3] {
            for dy in [-0.2, 0.0, 0.2] {
                ground = ground.max(self.map.height_at(dx, dy));
            }
        }
        let base = Pose::from_parts(
            Vector::new(0.0, 0.0, ground + self.model.config.spawn_height),
            Rotation::from_rotation_z(yaw),
        );
        self.robot.reset(world, base);
        let defaults: Vec<f32> = self.model.joints.iter().map(|j| j.default_pos).collect();
        for (max, j) in self.max_torques.iter_mut().zip(&self.model.joints) {
            *max = j.effort;
        }
        self.robot.set_targets(
            world,
            &defaults,
            &self.max_torques,
            self.model.config.kp,
            self.model.config.kd,
        );
        self.last_action.fill(0.0);
        self.step_in_episode = 0;
        // Every foot starts the episode standing.
        self.feet_air_s.fill(0.0);
        self.feet_were_down.fill(true);
        self.read_state(world);
        let d = self.curriculum.distance();
        self.spawn_treat(d);
    }

    /// Places the next treat `d` from the base, heading within the cone.
    pub(super) fn spawn_treat(&mut self, d: f32) {
        let half_cone = 0.5 * self.cfg.task.curriculum.cone_deg.to_radians();
        let yaw = self.yaw();
        let limit = 0.5 * self.map.size() - 1.0;
        let (x, y) = (self.state.pos.x, self.state.pos.y);
        let mut treat = None;
        for attempt in 0..16 {
            // After a few misses, widen to any heading that stays on the map.
            let spread = if attempt < 8 {
                half_cone
            } else {
                std::f32::consts::PI
            };
            let heading = yaw
                + if spread > 0.0 {
                    self.rng.random_range(-spread..=spread)
                } else {
                    0.0
                };
            let t = [x + d * heading.cos(), y + d * heading.sin()];
            if t[0].abs() < limit && t[1].abs() < limit {
                treat = Some(t);
                break;
            }
        }
        self.treat = treat.unwrap_or_else(|| {
            // Toward the centre: always on the map, since d_max fits it.
            let heading = (-y).atan2(-x);
            [x + d * heading.cos(), y + d * heading.sin()]
        });
        self.prev_dist = self.treat_distance();
    }

    pub(super) fn end_episode(&mut self, world: &mut PhysicsWorld, end: EpisodeEnd) {
        self.stats.episodes += 1;
        let next = self.next_level(self.curriculum.farthest_this_episode());
        self.stats.last_episode_fetches = self.curriculum.on_episode_end();
        self.stats.last_episode_end = Some(end);
        if next == self.level {
            self.reset(world);
        } else {
            // The treat curriculum starts again on the new level: carried
            // over, a `d` of 8 m would make the first episode there a climb
            // of the whole pyramid, and its likely miss a move straight
            // back (measured: envs then stayed on levels 0–4 of 10).
            self.move_to_level(world, next, self.cfg.task.curriculum.d_init);
        }
    }
}
