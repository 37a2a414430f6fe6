//! A pup's whole state, for a checkpoint that leaves its episode going:
//! everything a [`PupEnv`] changes as it plays. Its bodies, joints and
//! colliders live in the world, which is saved beside it (see
//! [`crate::saved`]); what is left out here (config, robot model, terrain
//! maps, slot) is made again from the config.

use serde::{Deserialize, Serialize};

use super::*;

/// What [`PupEnv::saved`] keeps.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct PupSaved {
    ground: RigidBodyHandle,
    robot: RobotHandles,
    terrain_collider: ColliderHandle,
    level: usize,
    rng: ChaCha8Rng,
    curriculum: Curriculum,
    treat: [f32; 2],
    prev_dist: f32,
    step_in_episode: u32,
    episode_steps: u32,
    last_action: Vec<f32>,
    targets: Vec<f32>,
    max_torques: Vec<f32>,
    torques: Vec<f32>,
    state: State,
    stats: EnvStats,
    feet_air_s: Vec<f32>,
    feet_were_down: Vec<bool>,
}

impl PupEnv {
    /// The pup's state in its episode (handles into its world included).
    pub(crate) fn saved(&self) -> PupSaved {
        PupSaved {
            ground: self.ground,
            robot: self.robot.clone(),
            terrain_collider: self.terrain_collider,
            level: self.level,
            rng: self.rng.clone(),
            curriculum: self.curriculum.clone(),
            treat: self.treat,
            prev_dist: self.prev_dist,
            step_in_episode: self.step_in_episode,
            episode_steps: self.episode_steps,
            last_action: self.last_action.clone(),
            targets: self.targets.clone(),
            max_torques: self.max_torques.clone(),
            torques: self.torques.clone(),
            state: self.state.clone(),
            stats: self.stats,
            feet_air_s: self.feet_air_s.clone(),
            feet_were_down: self.feet_were_down.clone(),
        }
    }

    /// Whether `s` fits this pup (made from the config it was saved under,
    /// which the caller checks): names the part whose size does not.
    pub(crate) fn check_saved(&self, s: &PupSaved) -> Result<(), String> {
        let joints = self.model.num_joints();
        let sizes = [
            (
                "robot joints",
                s.robot.joints.len(),
                self.robot.joints.len(),
            ),
            (
                "robot bodies",
                s.robot.bodies.len(),
                self.robot.bodies.len(),
            ),
            ("last action", s.last_action.len(), joints),
            ("targets", s.targets.len(), joints),
            ("torque bounds", s.max_torques.len(), joints),
            ("torques", s.torques.len(), joints),
            ("joint angles", s.state.q.len(), joints),
            ("joint speeds", s.state.qd.len(), joints),
            ("feet air times", s.feet_air_s.len(), self.feet_air_s.len()),
            (
                "feet contacts",
                s.feet_were_down.len(),
                self.feet_were_down.len(),
            ),
        ];
        for (what, got, want) in sizes {
            if got != want {
                return Err(format!("{what}: {got} saved, this pup has {want}"));
            }
        }
        if s.level >= self.terrain.levels.len() {
            return Err(format!(
                "terrain level {} saved, this terrain has {}",
                s.level,
                self.terrain.levels.len()
            ));
        }
        Ok(())
    }

    /// Takes `s` (passed by [`PupEnv::check_saved`]) as this pup's state;
    /// `world` must be the one saved with it.
    pub(crate) fn load_saved(&mut self, s: PupSaved, world: &PhysicsWorld) {
        self.map = self.terrain.levels[s.level].clone();
        self.ground = s.ground;
        self.robot = s.robot;
        self.robot.find_motor_joints(world);
        self.terrain_collider = s.terrain_collider;
        self.level = s.level;
        self.rng = s.rng;
        self.curriculum = s.curriculum;
        self.treat = s.treat;
        self.prev_dist = s.prev_dist;
        self.step_in_episode = s.step_in_episode;
        self.episode_steps = s.episode_steps;
        self.last_action = s.last_action;
        self.targets = s.targets;
        self.max_torques = s.max_torques;
        self.torques = s.torques;
        self.state = s.state;
        self.stats = s.stats;
        self.feet_air_s = s.feet_air_s;
        self.feet_were_down = s.feet_were_down;
    }
}
