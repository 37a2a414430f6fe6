//! A loaded robot: the URDF as a rapier template, its actuated joints,
//! what the config names (feet, knees, penalised links), and spawning
//! copies into worlds.

use std::path::{Path, PathBuf};

use pedigree_proto::{JointModel, MeshCollision, PdLaw, RobotConfig};
use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfMultibodyOptions, UrdfRobot};

use crate::error::SimError;

use super::checks::{collision_problems, description_problems};
use super::handles::{ActuatedJoint, JointHandleKind};
use super::visuals::{visuals_of, LinkVisuals};
use super::{slot_groups, JointSpec, RobotHandles, PUP_URDF, ROBOT_GROUP, TERRAIN_GROUP};

/// A loaded robot: the rapier template (cloned into each world), its
/// actuated joints and the link poses of its default stance.
#[derive(Debug, Clone)]
pub struct RobotModel {
    template: UrdfRobot,
    /// Actuated joints in URDF order.
    pub joints: Vec<JointSpec>,
    /// Index into the template's joints of each actuated joint.
    joint_index: Vec<usize>,
    root_link: usize,
    /// Pose of every link relative to the root at q0.
    stance: Vec<Pose>,
    /// Total mass, kg.
    pub mass: f32,
    /// Every link's visuals, in template (= body) order.
    pub links: Vec<LinkVisuals>,
    /// What loads but looks wrong (a collision shape of no size), one line
    /// each naming link and element.
    pub warnings: Vec<String>,
    link_masses: Vec<f32>,
    /// The config it was built with.
    pub config: RobotConfig,
    /// FNV-1a of the URDF's text: a saved sim state names the robot it
    /// holds by it (the same path may hold another robot).
    pub urdf_hash: u64,
}

impl RobotModel {
    /// Loads the URDF named by `cfg` (the embedded pup when `None`) and
    /// checks that `cfg` fits it.
    pub fn load(cfg: &RobotConfig, friction: f32) -> Result<RobotModel, SimError> {
        let (text, file) = match &cfg.urdf {
            None => (PUP_URDF.to_string(), PathBuf::from("<embedded pup>")),
            Some(path) => (
                std::fs::read_to_string(path).map_err(|e| SimError::Urdf {
                    file: path.clone(),
                    message: format!("cannot read: {e}"),
                })?,
                path.clone(),
            ),
        };
        let mesh_dir = file.parent().unwrap_or(Path::new(".")).to_path_buf();
        RobotModel::from_urdf_str(&text, &file, &mesh_dir, cfg, friction)
    }

    /// Builds the model from URDF text; `file` names it in errors.
    pub fn from_urdf_str(
        text: &str,
        file: &Path,
        mesh_dir: &Path,
        cfg: &RobotConfig,
        friction: f32,
    ) -> Result<RobotModel, SimError> {
        let urdf_err = |message: String| SimError::Urdf {
            file: file.to_path_buf(),
            message,
        };
        let options = UrdfLoaderOptions {
            collider_blueprint: ColliderBuilder::default()
                .density(0.0)
                .friction(friction)
                .collision_groups(InteractionGroups::new(
                    ROBOT_GROUP,
                    TERRAIN_GROUP,
                    InteractionTestMode::And,
                )),
            rigid_body_blueprint: RigidBodyBuilder::dynamic().can_sleep(false),
            mesh_converter: Some(match cfg.mesh_collision {
                MeshCollision::ConvexHull => MeshConverter::ConvexHull,
                // Decomposed below, once per mesh (`decomposition`): the
                // triangles are loaded as they are in the file, scaled.
                MeshCollision::ConvexDecomposition => {
                    MeshConverter::TriMeshWithFlags(TriMeshFlags::empty())
                }
                MeshCollision::Box => MeshConverter::Obb,
                MeshCollision::TriMesh => MeshConverter::TriMesh,
            }),
            ..UrdfLoaderOptions::default()
        };
        let (mut template, urdf) = UrdfRobot::from_str(text, options, mesh_dir)
            .map_err(|e| urdf_err(format!("does not parse: {e:#}")))?;
        if cfg.mesh_collision == MeshCollision::ConvexDecomposition {
            for c in template.links.iter_mut().flat_map(|l| &mut l.colliders) {
                if let Some(mesh) = c.collider.shape().as_trimesh() {
                    let parts =
                        crate::decomposition::convex_decomposition(mesh.vertices(), mesh.indices());
                    c.collider.set_shape(parts);
                }
            }
        }

        let mut is_child = vec![false; template.links.len()];
        for j in &template.joints {
            is_child[j.link2] = true;
        }
        let roots: Vec<usize> = (0..template.links.len())
            .filter(|&i| !is_child[i])
            .collect();
        let root_link = match roots.as_slice() {
            [root] => *root,
            _ => {
                return Err(urdf_err(format!(
                    "needs exactly one root link, found {}",
                    roots.len()
                )))
            }
        };
        // Every problem of the URDF and the config is collected, so one run
        // names them all.
        let (mut problems, warnings) = collision_problems(&template, &urdf, mesh_dir);
        if template.links[root_link].colliders.is_empty() {
            problems.push(format!(
                "the root (base) link `{}` has no collision shape: base contact could not be detected",
                urdf.links[template.links[root_link].urdf_link_index].name
            ));
        }
        let mut no_effort: Vec<String> = Vec::new();
        let mut joints = Vec::new();
        let mut joint_index = Vec::new();
        for (k, j) in template.joints.iter().enumerate() {
            let u = &urdf.joints[j.urdf_joint_index];
            match u.joint_type {
                rapier3d_urdf::urdf_rs::JointType::Revolute
                | rapier3d_urdf::urdf_rs::JointType::Continuous => {}
                rapier3d_urdf::urdf_rs::JointType::Fixed => continue,
                ref other => {
                    problems.push(format!(
                        "joint `{}` has type {other:?}; only revolute, continuous and fixed joints are supported",
                        u.name
                    ));
                    continue;
                }
            }
            let continuous = matches!(u.joint_type, rapier3d_urdf::urdf_rs::JointType::Continuous);
            let (lower, upper) = if continuous {
                (-std::f32::consts::PI, std::f32::consts::PI)
            } else {
                (u.limit.lower as f32, u.limit.upper as f32)
            };
            let effort = match cfg.effort_limits.get(&u.name) {
                Some(&e) => e,
                None => u.limit.effort as f32,
            };
            // A URDF velocity of 0 (or none) is no limit.
            let velocity = cfg
                .velocity_limits
                .get(&u.name)
                .copied()
                .or(Some(u.limit.velocity as f32))
                .filter(|v| *v > 0.0 && v.is_finite());
            if effort.is_nan() || effort <= 0.0 {
                no_effort.push(u.name.clone());
            }
            if !continuous && (lower.is_nan() || upper.is_nan() || lower >= upper) {
                problems.push(format!(
                    "joint `{}` has lower limit {lower} ≥ upper limit {upper}",
                    u.name
                ));
            }
            joints.push(JointSpec {
                name: u.name.clone(),
                lower,
                upper,
                effort,
                velocity,
                default_pos: 0.0,
            });
            joint_index.push(k);
        }
        if let Some(first) = no_effort.first() {
            problems.push(format!(
                "joint(s) {} have no positive <limit effort>: give them one in the URDF or under [robot.effort_limits] in the config (e.g. `{first} = 20.0`, N·m)",
                no_effort.join(", ")
            ));
        }
        if joints.is_empty() && problems.is_empty() {
            return Err(urdf_err("has no revolute joints to actuate".into()));
        }
        let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
        for (field, given) in [
            ("effort_limits", &cfg.effort_limits),
            ("velocity_limits", &cfg.velocity_limits),
        ] {
            for name in given.keys() {
                if !names.contains(&name.as_str()) {
                    problems.push(format!(
                        "`robot.{field}.{name}`: no such joint; joints: {}",
                        names.join(", ")
                    ));
                }
            }
        }
        let stance = cfg.stance();
        for name in stance.keys() {
            if !names.contains(&name.as_str()) {
                problems.push(format!(
                    "`robot.default_joint_pos.{name}`: no such joint; joints: {}",
                    names.join(", ")
                ));
            }
        }
        let unposed: Vec<&str> = names
            .iter()
            .copied()
            .filter(|n| !stance.contains_key(*n))
            .collect();
        if !unposed.is_empty() {
            problems.push(format!(
                "`robot.default_joint_pos` has no angle for joint(s) {} (every actuated joint needs one; e.g. `{} = 0.0` under [robot.default_joint_pos])",
                unposed.join(", "),
                unposed[0]
            ));
        }
        for spec in &mut joints {
            let Some(&q0) = stance.get(&spec.name) else {
                continue;
            };
            if q0 < spec.lower || q0 > spec.upper {
                problems.push(format!(
                    "`robot.default_joint_pos.{}`: {q0} is outside the joint's limits [{}, {}]",
                    spec.name, spec.lower, spec.upper
                ));
            }
            spec.default_pos = q0;
        }
        problems.extend(description_problems(&template, &urdf, root_link, cfg));
        if !problems.is_empty() {
            return Err(SimError::Robot {
                file: file.to_path_buf(),
                problems,
            });
        }

        let mass = urdf
            .links
            .iter()
            .map(|l| l.inertial.mass.value as f32)
            .sum();
        let links = template
            .links
            .iter()
            .map(|l| visuals_of(&urdf.links[l.urdf_link_index], mesh_dir))
            .collect();
        let link_masses = template
            .links
            .iter()
            .map(|l| urdf.links[l.urdf_link_index].inertial.mass.value as f32)
            .collect();
        let mut model = RobotModel {
            links,
            warnings,
            link_masses,
            template,
            joints,
            joint_index,
            root_link,
            stance: Vec::new(),
            mass,
            config: cfg.clone(),
            urdf_hash: pedigree_proto::obs::fnv1a64(text.as_bytes()),
        };
        model.stance = model.forward_kinematics();
        Ok(model)
    }

    /// Index of the root (base) link in template order.
    pub fn root_link(&self) -> usize {
        self.root_link
    }

    /// Number of actuated joints.
    pub fn num_joints(&self) -> usize {
        self.joints.len()
    }

    /// Names of the actuated joints, in action order.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    /// Links (template order) with at least one collision shape.
    pub fn colliding_links(&self) -> Vec<usize> {
        (0..self.template.links.len())
            .filter(|&i| !self.template.links[i].colliders.is_empty())
            .collect()
    }

    /// The feet: `[robot] feet` when given, else the likely ones
    /// ([`RobotModel::guessed_feet`]).
    pub fn feet(&self) -> Vec<usize> {
        match self.named_links(&self.config.feet) {
            Some(given) => given,
            None => self.guessed_feet(),
        }
    }

    /// The likely feet: colliding links at the ends of the kinematic tree
    /// (the parent of no joint) whose frames are the lowest in the default
    /// stance (within 5 cm of the lowest), so a leaf sensor or shoulder
    /// mount high on the body is not taken for one.
    pub fn guessed_feet(&self) -> Vec<usize> {
        let mut is_parent = vec![false; self.template.links.len()];
        for j in &self.template.joints {
            is_parent[j.link1] = true;
        }
        let leaves: Vec<usize> = self
            .colliding_links()
            .into_iter()
            .filter(|&i| !is_parent[i])
            .collect();
        let z = |i: usize| self.stance[i].translation.z;
        let lowest = leaves.iter().map(|&i| z(i)).fold(f32::INFINITY, f32::min);
        leaves
            .into_iter()
            .filter(|&i| z(i) <= lowest + 0.05)
            .collect()
    }

    /// Links whose frame near the ground ends an episode
    /// (`task.min_link_height`): `[robot] knees` when given, else those
    /// with a collision shape that are neither the base nor a foot.
    pub fn kneeling_links(&self) -> Vec<usize> {
        if let Some(given) = self.named_links(&self.config.knees) {
            return given;
        }
        let feet = self.feet();
        self.colliding_links()
            .into_iter()
            .filter(|&i| i != self.root_link && !feet.contains(&i))
            .collect()
    }

    /// Links whose ground contact is penalised (`[robot] penalised`).
    pub fn penalised_links(&self) -> Vec<usize> {
        self.named_links(&self.config.penalised).unwrap_or_default()
    }

    /// Whether the feet and knees are the config's (not guessed).
    pub fn described(&self) -> (bool, bool) {
        (!self.config.feet.is_empty(), !self.config.knees.is_empty())
    }

    /// The links `names` name, in that order; `None` for an empty list.
    /// Names were checked at load.
    fn named_links(&self, names: &[String]) -> Option<Vec<usize>> {
        if names.is_empty() {
            return None;
        }
        Some(
            names
                .iter()
                .filter_map(|n| self.links.iter().position(|l| &l.name == n))
                .collect(),
        )
    }

    /// URDF name of link `i` (template order).
    pub fn link_name(&self, i: usize) -> &str {
        &self.links[i].name
    }

    /// Mass of link `i` (template order), kg.
    pub fn link_mass(&self, i: usize) -> f32 {
        self.link_masses[i]
    }

    /// Link poses relative to the root with every actuated joint at q0
    /// (fixed joints at 0). A child is `parent · frame1 · Rx(q) · frame2⁻¹`,
    /// the same composition rapier's multibody uses.
    fn forward_kinematics(&self) -> Vec<Pose> {
        let links = &self.template.links;
        let root_pose = *links[self.root_link].body.position();
        let mut pose: Vec<Option<Pose>> = vec![None; links.len()];
        pose[self.root_link] = Some(Pose::IDENTITY);
        let angle_of = |k: usize| {
            self.joint_index
                .iter()
                .position(|&i| i == k)
                .map_or(0.0, |a| self.joints[a].default_pos)
        };
        // Parents may come after children in a URDF: sweep until settled.
        for _ in 0..links.len() {
            for (k, j) in self.template.joints.iter().enumerate() {
                if let (Some(parent), None) = (pose[j.link1], pose[j.link2]) {
                    let data = &j.joint;
                    let rot = Pose::from_rotation(Rotation::from_rotation_x(angle_of(k)));
                    pose[j.link2] =
                        Some(parent * data.local_frame1 * rot * data.local_frame2.inverse());
                }
            }
        }
        // Links the loader placed relative to the URDF root frame keep their
        // offset from the root body when unreachable (cannot happen for a tree).
        pose.into_iter()
            .enumerate()
            .map(|(i, p)| p.unwrap_or_else(|| root_pose.inverse() * *links[i].body.position()))
            .collect()
    }

    /// Puts actuated joint `a`'s implicit PD motor on `data`, holding its
    /// default angle: the same on the hinge or on a joint of its own.
    fn set_stance_motor(&self, data: &mut GenericJoint, a: usize) {
        let spec = &self.joints[a];
        data.set_motor_model(JointAxis::AngX, MotorModel::ForceBased)
            .set_motor_max_force(JointAxis::AngX, spec.effort)
            .set_motor_position(
                JointAxis::AngX,
                spec.default_pos,
                self.config.kp,
                self.config.kd,
            );
    }

    /// Inserts one copy of the robot into `world` with the root at `base`,
    /// with the collision groups of `slot` ([`slot_groups`]); with
    /// `motors_apart` (impulse joints, implicit law: the config's
    /// `physics.motors_apart`) each motor on a joint of its own.
    pub fn spawn(
        &self,
        world: &mut PhysicsWorld,
        model: JointModel,
        motors_apart: bool,
        base: Pose,
        slot: usize,
    ) -> RobotHandles {
        let mut robot = self.template.clone();
        for (link, stance) in robot.links.iter_mut().zip(&self.stance) {
            link.body.set_position(base * *stance, false);
        }
        if slot != 0 {
            let (robot_group, terrain_group) = slot_groups(slot);
            let groups =
                InteractionGroups::new(robot_group, terrain_group, InteractionTestMode::And);
            for link in &mut robot.links {
                for c in &mut link.colliders {
                    c.collider.set_collision_groups(groups);
                }
            }
        }
        // Configure every actuated joint's motor before insertion; under
        // the explicit law a joint has none (a motor row would keep it out
        // of the solver's SIMD lanes), and with its motor apart the motor
        // joint made after insertion holds it.
        let implicit = self.config.pd_law == PdLaw::Implicit;
        let apart = motors_apart && implicit && model == JointModel::Impulse;
        let motors = implicit && !apart;
        for (a, &k) in self.joint_index.iter().enumerate().filter(|_| motors) {
            self.set_stance_motor(&mut robot.joints[k].joint, a);
        }
        // Frames are read before insertion consumes the template.
        let frames: Vec<(Pose, Pose)> = self
            .joint_index
            .iter()
            .map(|&k| {
                let d = &robot.joints[k].joint;
                (d.local_frame1, d.local_frame2)
            })
            .collect();
        let (links, ends, handles): (_, Vec<_>, Vec<_>) = match model {
            JointModel::Impulse => {
                let h = robot.insert_using_impulse_joints(
                    &mut world.bodies,
                    &mut world.colliders,
                    &mut world.impulse_joints,
                );
                let handles = h
                    .joints
                    .iter()
                    .map(|j| JointHandleKind::Impulse(j.joint))
                    .collect();
                (
                    h.links,
                    h.joints.iter().map(|j| (j.link1, j.link2)).collect(),
                    handles,
                )
            }
            JointModel::Multibody => {
                let h = robot.insert_using_multibody_joints(
                    &mut world.bodies,
                    &mut world.colliders,
                    &mut world.multibody_joints,
                    UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
                );
                let handles = h
                    .joints
                    .iter()
                    .map(|j| {
                        JointHandleKind::Multibody(
                            j.joint
                                .expect("a tree URDF makes one multibody link per joint"),
                        )
                    })
                    .collect();
                (
                    h.links,
                    h.joints.iter().map(|j| (j.link1, j.link2)).collect(),
                    handles,
                )
            }
        };
        let joints = self
            .joint_index
            .iter()
            .zip(&frames)
            .enumerate()
            .map(|(a, (&k, &(frame1, frame2)))| ActuatedJoint {
                handle: handles[k],
                body1: ends[k].0,
                body2: ends[k].1,
                frame1,
                frame2,
                motor: apart.then(|| {
                    // The hinge's own frames: the motor reads the same
                    // angle about the same axis as a motor on the hinge.
                    let mut m = GenericJoint::new(JointAxesMask::empty());
                    m.set_local_frame1(frame1)
                        .set_local_frame2(frame2)
                        .set_contacts_enabled(false);
                    self.set_stance_motor(&mut m, a);
                    world.impulse_joints.insert(ends[k].0, ends[k].1, m, false)
                }),
            })
            .collect();
        let bodies: Vec<RigidBodyHandle> = links.iter().map(|l| l.body).collect();
        let handles = RobotHandles {
            base: bodies[self.root_link],
            base_collider: links[self.root_link].colliders[0].handle,
            colliders: links
                .iter()
                .flat_map(|l| l.colliders.iter().map(|c| c.handle))
                .collect(),
            bodies,
            joints,
            stance: self.stance.clone(),
            default_pos: self.joints.iter().map(|j| j.default_pos).collect(),
            model,
            pd_law: self.config.pd_law,
        };
        // Multibody links follow their joint coordinates, which start at 0.
        handles.reset(world, base);
        handles
    }
}
