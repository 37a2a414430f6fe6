//! The reward terms of a step and why an episode ends.

use super::*;

impl PupEnv {
    /// Whether any collider of link `l` (model order) touches the ground.
    pub(super) fn link_on_ground(&self, world: &PhysicsWorld, l: usize) -> bool {
        world.bodies[self.robot.bodies[l]]
            .colliders()
            .iter()
            .any(|&c| self.touches_ground(world, c))
    }

    /// legged_gym's feet air time, before its weight and `dt`: over the
    /// feet that touch down this step, the sum of their swings' lengths
    /// less [`FEET_AIR_TIME_TARGET_S`]. A foot counts as down when it
    /// touches the ground now or did at the end of the last step, which
    /// keeps a contact that flickers for a step from counting as a swing
    /// (legged_gym's `contact_filt`).
    pub(super) fn feet_air_time(&mut self, world: &PhysicsWorld, dt: f32) -> f32 {
        let mut sum = 0.0;
        for (k, &l) in self.air_timed_feet.iter().enumerate() {
            let down = self.link_on_ground(world, l);
            let counts_down = down || self.feet_were_down[k];
            self.feet_air_s[k] += dt;
            if counts_down {
                if self.feet_air_s[k] > dt {
                    sum += self.feet_air_s[k] - FEET_AIR_TIME_TARGET_S;
                }
                self.feet_air_s[k] = 0.0;
            }
            self.feet_were_down[k] = down;
        }
        sum
    }

    /// How many `robot.penalised` links touch the ground.
    pub(super) fn penalised_on_ground(&self, world: &PhysicsWorld) -> usize {
        self.penalised_links
            .iter()
            .filter(|&&l| self.link_on_ground(world, l))
            .count()
    }

    /// Whether collider `c` is in contact with the terrain.
    pub(super) fn touches_ground(&self, world: &PhysicsWorld, c: ColliderHandle) -> bool {
        world
            .narrow_phase
            .contact_pair(c, self.terrain_collider)
            .is_some_and(|p| p.has_any_active_contact())
    }

    /// The step's reward terms but the termination penalty (which needs
    /// the end cause), and whether a treat was fetched (then the next one
    /// is placed). `gravity` is the world's down in the base frame.
    pub(super) fn rewards(
        &mut self,
        world: &PhysicsWorld,
        action_rate: f32,
        gravity: Vector,
    ) -> (RewardTerms, bool) {
        let (kp, kd) = (self.model.config.kp, self.model.config.kd);
        let dt = self.cfg.policy_dt();
        let air_time = self.feet_air_time(world, dt);
        let w = &self.cfg.task.reward;
        let mut torque_sq = 0.0;
        for (i, &max) in self.max_torques.iter().enumerate() {
            let tau =
                (kp * (self.targets[i] - self.state.q[i]) - kd * self.state.qd[i]).clamp(-max, max);
            torque_sq += tau * tau;
        }
        let dist = self.treat_distance();
        let mut terms = RewardTerms {
            progress: w.progress * (self.prev_dist - dist),
            alive: w.alive * dt,
            torque: -w.torque * torque_sq * dt,
            action_rate: -w.action_rate * action_rate * dt,
            orientation: -w.orientation * (gravity.x * gravity.x + gravity.y * gravity.y) * dt,
            fetch: 0.0,
            termination: 0.0,
            link_contact: -w.link_contact * self.penalised_on_ground(world) as f32 * dt,
            feet_air_time: w.feet_air_time * air_time * dt,
        };
        self.prev_dist = dist;
        let fetched = dist < self.cfg.task.curriculum.epsilon;
        if fetched {
            terms.fetch = w.fetch;
            self.stats.fetches += 1;
            let next = self.curriculum.on_fetch();
            self.spawn_treat(next);
        }
        (terms, fetched)
    }

    /// Why the episode ends at this step, if it does (the first cause that
    /// holds, terminations before the time limit), and the knee that came
    /// down, if one did. `gravity` is the world's down in the base frame.
    pub(super) fn end_cause(
        &self,
        world: &PhysicsWorld,
        gravity: Vector,
    ) -> (Option<EpisodeEnd>, Option<usize>) {
        let half = 0.5 * self.map.size() - 0.5;
        let base_contact = self.touches_ground(world, self.robot.base_collider);
        let tilted = -gravity.z < self.cos_max_tilt;
        let off_map = self.state.pos.x.abs() > half || self.state.pos.y.abs() > half;
        let fell = self.state.pos.z < self.map.height_at(self.state.pos.x, self.state.pos.y) - 0.5;
        let clearance = self.cfg.task.min_link_height;
        let knelt = self.kneeling_links.iter().copied().find(|&l| {
            let t = world.bodies[self.robot.bodies[l]].translation();
            t.z - self.map.height_at(t.x, t.y) < clearance
        });
        let end = if fell {
            Some(EpisodeEnd::Fell)
        } else if off_map {
            Some(EpisodeEnd::OffMap)
        } else if tilted {
            Some(EpisodeEnd::Tilt)
        } else if base_contact {
            Some(EpisodeEnd::BaseContact)
        } else if knelt.is_some() {
            Some(EpisodeEnd::Knee)
        } else if self.step_in_episode >= self.episode_steps {
            Some(EpisodeEnd::TimeLimit)
        } else {
            None
        };
        (end, knelt)
    }
}
