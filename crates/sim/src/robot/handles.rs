//! One robot inside one world: reading its joints, driving its PD
//! targets or torques, limiting joint speeds, resets.

use pedigree_proto::{JointModel, PdLaw};
use rapier3d::prelude::*;

/// The joint of an actuated joint in either formulation.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub(super) enum JointHandleKind {
    Impulse(ImpulseJointHandle),
    Multibody(MultibodyJointHandle),
}

/// Slows joint `j` to `limit` rad/s if it is faster; whether it was.
fn clamp_joint_speed(world: &mut PhysicsWorld, j: &ActuatedJoint, limit: f32) -> bool {
    match j.handle {
        JointHandleKind::Impulse(_) => {
            let (b1, b2) = (&world.bodies[j.body1], &world.bodies[j.body2]);
            let axis = *b1.rotation() * j.frame1.rotation * Vector::X;
            let qd = (b2.angvel() - b1.angvel()).dot(axis);
            let excess = qd - qd.clamp(-limit, limit);
            if excess == 0.0 {
                return false;
            }
            // The impulse J about `axis` changes the relative speed by
            // J·(a·I₁⁻¹a + a·I₂⁻¹a); solve that for the excess.
            let w1 = b1.mass_properties().effective_world_inv_inertia * axis;
            let w2 = b2.mass_properties().effective_world_inv_inertia * axis;
            let k = axis.dot(w1) + axis.dot(w2);
            // Two bodies with locked rotations have no inverse inertia
            // about the axis: nothing can slow them, so nothing is done.
            if !k.is_finite() || k <= 0.0 {
                return false;
            }
            let impulse = axis * (excess / k);
            world.bodies[j.body1].apply_torque_impulse(impulse, false);
            world.bodies[j.body2].apply_torque_impulse(-impulse, false);
            true
        }
        JointHandleKind::Multibody(h) => {
            let Some((mb, link_id)) = world.multibody_joints.get_mut(h) else {
                return false;
            };
            let Some(dof) = mb.link(link_id).map(|l| l.assembly_id()) else {
                return false;
            };
            let mut velocities = mb.generalized_velocity_mut();
            let qd = velocities[dof];
            let clamped = qd.clamp(-limit, limit);
            velocities[dof] = clamped;
            clamped != qd
        }
    }
}

/// The joint whose motor drives actuated joint `j`, in either formulation:
/// its motor joint when the motor is apart, else the joint itself.
fn motor_mut<'w>(world: &'w mut PhysicsWorld, j: &ActuatedJoint) -> Option<&'w mut GenericJoint> {
    match j.motor.map_or(j.handle, JointHandleKind::Impulse) {
        JointHandleKind::Impulse(h) => world.impulse_joints.get_mut(h, false).map(|j| &mut j.data),
        JointHandleKind::Multibody(h) => world
            .multibody_joints
            .get_mut(h)
            .and_then(|(mb, link_id)| mb.link_mut(link_id))
            .map(|link| &mut link.joint.data),
    }
}

/// An actuated joint of one robot in one world: its joint, the two
/// bodies it joins and its frames on them.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct ActuatedJoint {
    pub(super) handle: JointHandleKind,
    pub(super) body1: RigidBodyHandle,
    pub(super) body2: RigidBodyHandle,
    pub(super) frame1: Pose,
    pub(super) frame2: Pose,
    /// The joint of its own that holds the motor (`physics.motors_apart`),
    /// or `None` when the motor is on `handle` (or there is none). Not
    /// saved, so saved states keep their format: found again in the world
    /// by [`RobotHandles::find_motor_joints`] after a load.
    #[serde(skip)]
    pub(super) motor: Option<ImpulseJointHandle>,
}

/// One robot inside one world (its handles are saved with the world in a
/// checkpoint: a pup moved to another level gets new ones).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RobotHandles {
    /// The root (base) body.
    pub base: RigidBodyHandle,
    /// The base's first collider (base contact ends an episode).
    pub base_collider: ColliderHandle,
    /// Every collider of the robot.
    pub colliders: Vec<ColliderHandle>,
    /// Every link body, in template order.
    pub bodies: Vec<RigidBodyHandle>,
    pub(crate) joints: Vec<ActuatedJoint>,
    pub(super) stance: Vec<Pose>,
    pub(super) default_pos: Vec<f32>,
    /// The joint formulation in use.
    pub model: JointModel,
    /// Where the PD law is applied.
    pub pd_law: PdLaw,
}

impl RobotHandles {
    /// Reads joint angles and velocities into `q` and `qd`.
    pub fn read_joints(&self, world: &PhysicsWorld, q: &mut [f32], qd: &mut [f32]) {
        for (i, j) in self.joints.iter().enumerate() {
            match j.handle {
                JointHandleKind::Impulse(h) => {
                    let b1 = &world.bodies[j.body1];
                    let b2 = &world.bodies[j.body2];
                    let joint = world.impulse_joints.get(h).expect("robot joint exists");
                    q[i] = joint
                        .data
                        .as_revolute()
                        .map_or(0.0, |r| r.angle(b1.rotation(), b2.rotation()));
                    let axis = *b1.rotation() * j.frame1.rotation * Vector::X;
                    qd[i] = (b2.angvel() - b1.angvel()).dot(axis);
                }
                JointHandleKind::Multibody(h) => {
                    let (mb, link_id) = world.multibody_joints.get(h).expect("robot joint exists");
                    let link = mb.link(link_id).expect("link exists");
                    q[i] = link.joint.coords()[3];
                    qd[i] = mb.joint_velocity(link)[0];
                }
            }
        }
    }

    /// Finds each actuated joint's motor joint in `world` (a joint between
    /// its two bodies with no locked axis and a motor about its axis, as
    /// `physics.motors_apart` makes), or none: after a saved state is
    /// loaded, whose handles do not carry them.
    pub(crate) fn find_motor_joints(&mut self, world: &PhysicsWorld) {
        for j in &mut self.joints {
            j.motor = world
                .impulse_joints
                .joints_between(j.body1, j.body2)
                .find(|(_, joint)| {
                    joint.data.locked_axes.is_empty()
                        && joint.data.motor_axes.contains(JointAxesMask::ANG_X)
                })
                .map(|(h, _)| h);
        }
    }

    /// The parent and child bodies of actuated joint `i` (URDF order).
    pub fn joint_bodies(&self, i: usize) -> (RigidBodyHandle, RigidBodyHandle) {
        (self.joints[i].body1, self.joints[i].body2)
    }

    /// The largest distance, m, between the two bodies' anchors of any
    /// actuated joint: zero for an exact joint, the constraint drift for
    /// impulse joints.
    pub fn max_anchor_drift(&self, world: &PhysicsWorld) -> f32 {
        self.joints
            .iter()
            .map(|j| {
                let a1 = world.bodies[j.body1].position() * j.frame1.translation;
                let a2 = world.bodies[j.body2].position() * j.frame2.translation;
                (a1 - a2).length()
            })
            .fold(0.0, f32::max)
    }

    /// Sets every actuated joint's PD target (rad) and the most torque its
    /// motor may apply (N·m). Does nothing under the explicit law, whose
    /// torques [`RobotHandles::apply_pd_torques`] applies.
    pub fn set_targets(
        &self,
        world: &mut PhysicsWorld,
        targets: &[f32],
        max_torques: &[f32],
        kp: f32,
        kd: f32,
    ) {
        if self.pd_law == PdLaw::Explicit {
            return;
        }
        for ((j, &target), &max) in self.joints.iter().zip(targets).zip(max_torques) {
            if let Some(data) = motor_mut(world, j) {
                data.set_motor_position(JointAxis::AngX, target, kp, kd);
                data.set_motor_max_force(JointAxis::AngX, max);
            }
        }
    }

    /// Brings every actuated joint faster than its limit (rad/s; `None`:
    /// none) back to the limit, and returns how many it slowed. An impulse
    /// joint gets an equal and opposite angular impulse about its axis on its
    /// two bodies, which keeps their angular momentum; a multibody joint has
    /// its coordinate's velocity set. Slowing a joint moves its neighbours'
    /// relative speeds a little, so the sweep is repeated (at most three
    /// times) until none is over.
    pub fn clamp_joint_speeds(
        &self,
        world: &mut PhysicsWorld,
        limits: impl Iterator<Item = Option<f32>> + Clone,
    ) -> usize {
        let mut slowed = 0;
        for _ in 0..3 {
            let mut over = 0;
            for (j, limit) in self.joints.iter().zip(limits.clone()) {
                if let Some(v) = limit {
                    over += usize::from(clamp_joint_speed(world, j, v));
                }
            }
            slowed += over;
            if over == 0 {
                break;
            }
        }
        slowed
    }

    /// Sets the most torque each actuated joint's motor may apply (N·m).
    /// Does nothing under the explicit law.
    pub fn set_max_torques(&self, world: &mut PhysicsWorld, max_torques: &[f32]) {
        if self.pd_law == PdLaw::Explicit {
            return;
        }
        for (j, &max) in self.joints.iter().zip(max_torques) {
            if let Some(data) = motor_mut(world, j) {
                data.set_motor_max_force(JointAxis::AngX, max);
            }
        }
    }

    /// The explicit PD law for the next physics step: from the joint angles
    /// `q` and velocities `qd` (as [`RobotHandles::read_joints`] gives
    /// them), each joint's torque `τ = clip(kp·(target − q) − kd·qd,
    /// ±max_torque)` about its axis, on its child body and the opposite on
    /// its parent, in place of the torques of the step before. Writes the
    /// torques into `torques`. Impulse joints only (the config refuses the
    /// explicit law with multibody joints).
    #[allow(clippy::too_many_arguments)]
    pub fn apply_pd_torques(
        &self,
        world: &mut PhysicsWorld,
        q: &[f32],
        qd: &[f32],
        targets: &[f32],
        max_torques: &[f32],
        gains: (f32, f32),
        torques: &mut [f32],
    ) {
        let (kp, kd) = gains;
        for &b in &self.bodies {
            world.bodies[b].reset_torques(false);
        }
        for (i, j) in self.joints.iter().enumerate() {
            let max = max_torques[i];
            let tau = (kp * (targets[i] - q[i]) - kd * qd[i]).clamp(-max, max);
            torques[i] = tau;
            let axis = *world.bodies[j.body1].rotation() * j.frame1.rotation * Vector::X;
            world.bodies[j.body2].add_torque(axis * tau, false);
            world.bodies[j.body1].add_torque(-(axis * tau), false);
        }
    }

    /// Puts the robot back in its default stance at `base`, at rest.
    pub fn reset(&self, world: &mut PhysicsWorld, base: Pose) {
        for (&body, stance) in self.bodies.iter().zip(&self.stance) {
            let rb = &mut world.bodies[body];
            // Undo a quarantine (rapier disables bodies that went non-finite).
            rb.set_enabled(true);
            rb.set_position(base * *stance, true);
            rb.set_linvel(Vector::ZERO, true);
            rb.set_angvel(Vector::ZERO, true);
            rb.reset_forces(true);
            rb.reset_torques(true);
        }
        for &c in &self.colliders {
            if let Some(collider) = world.colliders.get_mut(c) {
                collider.set_enabled(true);
            }
        }
        if self.model == JointModel::Multibody {
            let mut q = vec![0.0; self.joints.len()];
            let mut qd = vec![0.0; self.joints.len()];
            self.read_joints(world, &mut q, &mut qd);
            for (i, j) in self.joints.iter().enumerate() {
                if let JointHandleKind::Multibody(h) = j.handle {
                    if let Some((mb, link_id)) = world.multibody_joints.get_mut(h) {
                        if let Some(link) = mb.link_mut(link_id) {
                            link.joint.apply_displacement(&[self.default_pos[i] - q[i]]);
                        }
                    }
                }
            }
            if let Some((mb, _)) = self
                .multibody()
                .and_then(|h| world.multibody_joints.get_mut(h))
            {
                mb.generalized_velocity_mut().fill(0.0);
            }
            self.sync_multibody_root(world);
        }
    }

    /// A handle into the robot's multibody (any of its joints), if it is one.
    fn multibody(&self) -> Option<MultibodyJointHandle> {
        self.joints.iter().find_map(|j| match j.handle {
            JointHandleKind::Multibody(h) => Some(h),
            JointHandleKind::Impulse(_) => None,
        })
    }

    /// Multibody links follow their joint coordinates and root pose: after
    /// the root body was moved by hand, re-read it and re-place the links.
    /// Does nothing for impulse joints, whose bodies are the state.
    pub fn sync_multibody_root(&self, world: &mut PhysicsWorld) {
        let Some(h) = self.multibody() else {
            return;
        };
        let PhysicsWorld {
            bodies,
            multibody_joints,
            ..
        } = world;
        if let Some((mb, _)) = multibody_joints.get_mut(h) {
            mb.forward_kinematics(bodies, true);
            mb.update_rigid_bodies(bodies, false);
        }
    }
}
