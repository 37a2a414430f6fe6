//! The robot (`[robot]`): its URDF and its PD controller.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::{MeshCollision, PdLaw};

/// The robot: its URDF and its PD controller,
/// `τ = clip(Kp·(scale·a + q0 − q) − Kd·q̇, ±effort)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// URDF file; relative paths are relative to the config file. `None`
    /// uses the pup shipped in `configs/robots/pup.urdf` (embedded).
    pub urdf: Option<PathBuf>,
    /// Proportional gain, N·m/rad.
    pub kp: f32,
    /// Derivative gain, N·m·s/rad.
    pub kd: f32,
    /// Where the PD law is applied. Not written when implicit, so configs
    /// stored before it existed read back as they were.
    #[serde(skip_serializing_if = "PdLaw::is_implicit")]
    pub pd_law: PdLaw,
    /// Action → joint-target scale, rad.
    pub action_scale: f32,
    /// Actions are clipped to ±this before use.
    pub action_clip: f32,
    /// Default joint angles q0 by joint name, rad. Every actuated joint
    /// needs one; with the embedded pup (`urdf` unset) the joints not named
    /// keep [`RobotConfig::pup_stance`], and no other robot inherits it.
    pub default_joint_pos: BTreeMap<String, f32>,
    /// Effort limits by joint name, N·m, for joints whose URDF has none
    /// (or to override it); a joint with neither is an error.
    pub effort_limits: BTreeMap<String, f32>,
    /// Velocity limits by joint name, rad/s, for joints whose URDF has none
    /// (or to override it); a joint with neither has none.
    pub velocity_limits: BTreeMap<String, f32>,
    /// Enforce the velocity limits: at every physics step a joint at or
    /// past its limit gets no torque that would speed it up further
    /// (braking keeps the full effort), and after the step one still over
    /// it is slowed to it. Off by default, as in legged_gym: the pup's
    /// calibrated gaits swing joints past its URDF's 20 rad/s.
    pub enforce_velocity_limits: bool,
    /// How meshes in `<collision>` elements become collision shapes (STL,
    /// OBJ and Collada files, relative to the URDF; `scale` honoured).
    pub mesh_collision: MeshCollision,
    /// Height of the base above the terrain at spawn, m.
    pub spawn_height: f32,
    /// The feet, by link name: the links meant to touch the ground.
    /// Empty (the default): guessed, the lowest colliding leaves of the
    /// kinematic tree in the default pose (`pedigree robot check` prints
    /// them).
    pub feet: Vec<String>,
    /// The knees, by link name: links whose frame within
    /// `task.min_link_height` of the ground ends an episode. Empty (the
    /// default): guessed, every colliding link but the base and the feet.
    pub knees: Vec<String>,
    /// Links whose collision shapes touching the ground cost
    /// `task.reward.link_contact` per second each (thighs, a belly plate).
    /// Empty (the default): none, since a stock robot's shins often rest
    /// on the ground beside its toes.
    pub penalised: Vec<String>,
}

impl RobotConfig {
    /// The embedded pup's stance, rad by joint name (also in
    /// `configs/robots/pup.toml`).
    pub fn pup_stance() -> BTreeMap<String, f32> {
        let mut q0 = BTreeMap::new();
        for leg in ["fl", "fr", "rl", "rr"] {
            let abduction = if leg.ends_with('l') { 0.1 } else { -0.1 };
            let thigh = if leg.starts_with('f') { 0.8 } else { 1.0 };
            q0.insert(format!("{leg}_hip"), abduction);
            q0.insert(format!("{leg}_thigh"), thigh);
            q0.insert(format!("{leg}_calf"), -1.5);
        }
        q0
    }

    /// The default pose asked for, by joint name: the config's own, over
    /// the pup's stance when the robot is the embedded pup.
    pub fn stance(&self) -> BTreeMap<String, f32> {
        let mut q0 = if self.urdf.is_none() {
            RobotConfig::pup_stance()
        } else {
            BTreeMap::new()
        };
        q0.extend(self.default_joint_pos.iter().map(|(k, v)| (k.clone(), *v)));
        q0
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            urdf: None,
            kp: 40.0,
            kd: 1.0,
            pd_law: PdLaw::Implicit,
            action_scale: 0.25,
            action_clip: 10.0,
            default_joint_pos: BTreeMap::new(),
            effort_limits: BTreeMap::new(),
            velocity_limits: BTreeMap::new(),
            enforce_velocity_limits: false,
            mesh_collision: MeshCollision::ConvexHull,
            spawn_height: 0.34,
            feet: Vec::new(),
            knees: Vec::new(),
            penalised: Vec::new(),
        }
    }
}
