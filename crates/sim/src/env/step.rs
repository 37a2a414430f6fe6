//! Stepping: the action into PD targets, the physics steps of a world's
//! pups together, then each pup's end of step.

use super::*;

impl PupEnv {
    /// Each motor's torque bound under the velocity limits: its effort, or
    /// 0 for a joint at or past its limit whose PD torque would speed it up
    /// further. Whether any bound changed.
    pub(super) fn limit_torques(&mut self) -> bool {
        let (kp, kd) = (self.model.config.kp, self.model.config.kd);
        let mut changed = false;
        for (i, spec) in self.model.joints.iter().enumerate() {
            let qd = self.state.qd[i];
            let speeding_up = (kp * (self.targets[i] - self.state.q[i]) - kd * qd) * qd > 0.0;
            let max = match spec.velocity {
                Some(v) if qd.abs() >= v && speeding_up => 0.0,
                _ => spec.effort,
            };
            changed |= max != self.max_torques[i];
            self.max_torques[i] = max;
        }
        changed
    }

    /// Applies `action`, steps physics `decimation` times, writes the next
    /// observation into `obs` (after an automatic reset when the episode
    /// ended) and returns the step's reward and flags. For a pup alone in
    /// `world`; pups that share one are stepped together by [`step_world`].
    pub fn step(&mut self, world: &mut PhysicsWorld, action: &[f32], obs: &mut [f32]) -> StepInfo {
        self.step_keeping_final(world, action, obs, None)
    }

    /// [`PupEnv::step`], also writing into `final_obs`, when the episode
    /// ended, its last observation (before the reset; after a non-finite
    /// state, which has none, the first one of the next episode).
    ///
    /// # Panics
    /// When the pup shares its world: a step of that world moves the
    /// others too ([`step_world`] steps them all).
    pub fn step_keeping_final(
        &mut self,
        world: &mut PhysicsWorld,
        action: &[f32],
        obs: &mut [f32],
        final_obs: Option<&mut [f32]>,
    ) -> StepInfo {
        assert!(
            self.alone,
            "one pup of a shared world cannot be stepped alone (physics.pups_per_world > 1)"
        );
        let mut info = [StepInfo::default()];
        step_world(
            world,
            std::slice::from_mut(self),
            action,
            obs,
            final_obs,
            &mut info,
        );
        info[0]
    }

    /// Before the physics steps of a policy step: the PD targets from
    /// `action`. Returns the action-rate sum the reward needs.
    pub(super) fn begin_step(&mut self, world: &mut PhysicsWorld, action: &[f32]) -> f32 {
        let rc = &self.model.config;
        let (kp, kd) = (rc.kp, rc.kd);
        let mut action_rate = 0.0;
        for (i, (&a, spec)) in action.iter().zip(&self.model.joints).enumerate() {
            // A non-finite action is treated as zero rather than fed to physics.
            let a = if a.is_finite() {
                a.clamp(-rc.action_clip, rc.action_clip)
            } else {
                0.0
            };
            action_rate += (a - self.last_action[i]).powi(2);
            self.last_action[i] = a;
            self.targets[i] =
                (spec.default_pos + rc.action_scale * a).clamp(spec.lower, spec.upper);
        }
        if self.velocity_limited {
            self.limit_torques();
        }
        self.robot
            .set_targets(world, &self.targets, &self.max_torques, kp, kd);
        action_rate
    }

    /// Before physics step `k` of a policy step.
    pub(super) fn before_physics(&mut self, world: &mut PhysicsWorld, k: u32) {
        let explicit = self.model.config.pd_law == PdLaw::Explicit;
        // A light shin reaches 40 rad/s within one policy step, so the
        // velocity limits are checked at every physics step: no torque
        // that would speed a joint past its limit, and after the step
        // (below) what contacts and gravity added is taken off again.
        // The explicit PD law needs the joint state at every physics
        // step anyway.
        if k > 0 && (self.velocity_limited || explicit) {
            self.robot
                .read_joints(world, &mut self.state.q, &mut self.state.qd);
            if self.velocity_limited && self.limit_torques() {
                self.robot.set_max_torques(world, &self.max_torques);
            }
        }
        if explicit {
            let gains = (self.model.config.kp, self.model.config.kd);
            self.robot.apply_pd_torques(
                world,
                &self.state.q,
                &self.state.qd,
                &self.targets,
                &self.max_torques,
                gains,
                &mut self.torques,
            );
        }
    }

    /// After a physics step that left the pup finite.
    pub(super) fn after_physics(&mut self, world: &mut PhysicsWorld) {
        if self.velocity_limited {
            self.robot
                .clamp_joint_speeds(world, self.model.joints.iter().map(|j| j.velocity));
        }
    }

    /// Whether rapier quarantined (rolled back and disabled, for a state
    /// gone non-finite) a body or collider of this pup in the last step.
    pub(super) fn quarantined(&self, world: &PhysicsWorld) -> bool {
        let q = world.quarantine();
        q.bodies().iter().any(|b| self.robot.bodies.contains(b))
            || q.colliders()
                .iter()
                .any(|c| self.robot.colliders.contains(c) || *c == self.terrain_collider)
    }

    /// After the physics steps of a policy step: rewards, why the episode
    /// ended (if it did), the next observation.
    pub(super) fn end_step(
        &mut self,
        world: &mut PhysicsWorld,
        action_rate: f32,
        quarantined: bool,
        obs: &mut [f32],
        final_obs: Option<&mut [f32]>,
    ) -> StepInfo {
        self.read_state(world);
        self.step_in_episode += 1;

        let mut info = StepInfo::default();
        if quarantined || !self.state.is_finite() {
            self.stats.nan_resets += 1;
            info.end = Some(EpisodeEnd::NonFinite);
            self.end_episode(world, EpisodeEnd::NonFinite);
            self.write_obs(obs);
            if let Some(f) = final_obs {
                f.copy_from_slice(obs);
            }
            return info;
        }

        // The reward's orientation term and the tilt check read the same
        // projected gravity.
        let gravity = self.state.rot.inverse() * Vector::NEG_Z;
        let (mut terms, fetched) = self.rewards(world, action_rate, gravity);
        info.fetched = fetched;
        (info.end, info.knelt) = self.end_cause(world, gravity);
        if info.terminated() {
            terms.termination = -self.cfg.task.reward.termination;
        }
        info.terms = terms;
        info.reward = terms.total();
        if let Some(end) = info.end {
            if let Some(f) = final_obs {
                self.write_obs(f);
            }
            self.end_episode(world, end);
        }
        self.write_obs(obs);
        info
    }
}

/// Steps every pup of one world once: each with its slice of `actions`
/// (`envs.len() × action_dim`), physics `decimation` times for all of them
/// together, then each one's reward, flags and next observation into its
/// rows of `obs` (and of `final_obs`, as [`PupEnv::step_keeping_final`]
/// writes them) and `infos`. The pups must be every pup of `world`.
pub fn step_world(
    world: &mut PhysicsWorld,
    envs: &mut [PupEnv],
    actions: &[f32],
    obs: &mut [f32],
    mut final_obs: Option<&mut [f32]>,
    infos: &mut [StepInfo],
) {
    let n = envs.len();
    let a = actions.len() / n.max(1);
    let d = obs.len() / n.max(1);
    let decimation = envs.first().map_or(0, |e| e.cfg.physics.decimation);
    let mut rates = [0.0f32; pedigree_proto::config::MAX_PUPS_PER_WORLD as usize];
    let mut quarantined = [false; pedigree_proto::config::MAX_PUPS_PER_WORLD as usize];
    for (i, env) in envs.iter_mut().enumerate() {
        rates[i] = env.begin_step(world, &actions[i * a..(i + 1) * a]);
    }
    for k in 0..decimation {
        for (i, env) in envs.iter_mut().enumerate() {
            if !quarantined[i] {
                env.before_physics(world, k);
            }
        }
        world.step();
        // Rapier quarantines (rolls back and disables) bodies whose state
        // went non-finite; that counts as non-finite here too. A pup alone
        // in its world stops there; in a shared one the others go on.
        let any = !world.quarantine().is_empty();
        for (i, env) in envs.iter_mut().enumerate() {
            if quarantined[i] {
                continue;
            }
            if any && env.quarantined(world) {
                quarantined[i] = true;
            } else {
                env.after_physics(world);
            }
        }
        if quarantined[..n].iter().all(|&q| q) {
            break;
        }
    }
    for (i, env) in envs.iter_mut().enumerate() {
        let f = final_obs.as_deref_mut().map(|f| &mut f[i * d..(i + 1) * d]);
        infos[i] = env.end_step(
            world,
            rates[i],
            quarantined[i],
            &mut obs[i * d..(i + 1) * d],
            f,
        );
    }
}
