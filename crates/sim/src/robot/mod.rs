//! The robot: a URDF loaded with rapier3d-urdf, its actuated joints in URDF
//! order, and per-world handles to read joint state and drive the PD motors.
//!
//! The PD law `τ = clip(Kp·(target − q) − Kd·q̇, ±effort)` runs either
//! inside rapier's joint motors (force-based model, `robot.pd_law =
//! "implicit"`), so the solver applies it implicitly at every physics step,
//! or explicitly (`"explicit"`): [`RobotHandles::apply_pd_torques`] puts the
//! torque on each joint's two bodies before every physics step, which leaves
//! the joints without motor rows, so rapier may solve them in SIMD lanes.

//!
//! * [`model`]: the URDF loaded into a [`RobotModel`], its queries, and
//!   spawning copies of it into worlds;
//! * [`handles`]: one copy in one world ([`RobotHandles`]): joint state,
//!   PD targets and torques, resets;
//! * [`visuals`]: the links' visuals for viewers;
//! * [`checks`]: what is wrong with a URDF or with the config's link lists.

mod checks;
mod handles;
mod model;
#[cfg(test)]
mod tests;
mod visuals;

pub use handles::RobotHandles;
pub use model::RobotModel;
pub use visuals::{rpy_to_quat, LinkVisuals, Visual, VisualShape};

use rapier3d::prelude::*;

/// The URDF shipped in `configs/robots/pup.urdf`, embedded so the binary
/// runs from anywhere.
pub const PUP_URDF: &str = include_str!("../../../../configs/robots/pup.urdf");

/// Collision group of robot links (of the pup in slot 0 of its world).
pub const ROBOT_GROUP: Group = Group::GROUP_1;
/// Collision group of the terrain (of the pup in slot 0 of its world).
pub const TERRAIN_GROUP: Group = Group::GROUP_2;

/// The collision groups `(robot, terrain)` of the pup in `slot` of a world
/// shared by several (two bits of 32 each, so 16 slots): a pup's links
/// touch its own terrain only, never another pup or another's terrain.
/// Slot 0 has [`ROBOT_GROUP`] and [`TERRAIN_GROUP`].
pub fn slot_groups(slot: usize) -> (Group, Group) {
    assert!(slot < 16, "a world holds at most 16 pups (slot {slot})");
    (
        Group::from_bits_truncate(1 << (2 * slot)),
        Group::from_bits_truncate(1 << (2 * slot + 1)),
    )
}

/// One actuated joint, as read from the URDF.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    /// URDF joint name.
    pub name: String,
    /// Lower limit, rad.
    pub lower: f32,
    /// Upper limit, rad.
    pub upper: f32,
    /// Effort limit, N·m (the PD torque is clipped to it).
    pub effort: f32,
    /// Velocity limit, rad/s: past it, no torque speeds the joint up
    /// further. `None` when neither the URDF nor the config gives one.
    pub velocity: Option<f32>,
    /// Default angle q0, rad.
    pub default_pos: f32,
}
