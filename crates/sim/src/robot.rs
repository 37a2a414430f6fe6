//! The robot: a URDF loaded with rapier3d-urdf, its actuated joints in URDF
//! order, and per-world handles to read joint state and drive the PD motors.
//!
//! The PD law `τ = clip(Kp·(target − q) − Kd·q̇, ±effort)` runs either
//! inside rapier's joint motors (force-based model, `robot.pd_law =
//! "implicit"`), so the solver applies it implicitly at every physics step,
//! or explicitly (`"explicit"`): [`RobotHandles::apply_pd_torques`] puts the
//! torque on each joint's two bodies before every physics step, which leaves
//! the joints without motor rows, so rapier may solve them in SIMD lanes.

use std::path::{Path, PathBuf};

use pedigree_proto::{JointModel, MeshCollision, PdLaw, RobotConfig};
use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfMultibodyOptions, UrdfRobot};

use crate::error::SimError;

/// The URDF shipped in `configs/robots/pup.urdf`, embedded so the binary
/// runs from anywhere.
pub const PUP_URDF: &str = include_str!("../../../configs/robots/pup.urdf");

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

/// A visual shape of a link, from the URDF's `<visual>` (for viewers).
#[derive(Debug, Clone, PartialEq)]
pub enum VisualShape {
    /// A box of these full extents, m.
    Box {
        /// x, y, z extents.
        size: [f32; 3],
    },
    /// A cylinder along its local z.
    Cylinder {
        /// Radius, m.
        radius: f32,
        /// Length, m.
        length: f32,
    },
    /// A capsule along its local z.
    Capsule {
        /// Radius, m.
        radius: f32,
        /// Length of the cylindrical part, m.
        length: f32,
    },
    /// A sphere.
    Sphere {
        /// Radius, m.
        radius: f32,
    },
    /// A mesh file (STL, OBJ or Collada), for a viewer to load.
    Mesh {
        /// The URDF's filename.
        filename: String,
        /// Where it is: `filename` relative to the URDF's folder.
        path: PathBuf,
        /// The URDF's `scale` per axis (1 when it gives none).
        scale: [f32; 3],
    },
}

/// One `<visual>` of a link: its shape, its origin in the link frame and
/// its colour when the URDF gives one.
#[derive(Debug, Clone, PartialEq)]
pub struct Visual {
    /// Its primitive or mesh, with sizes in metres.
    pub shape: VisualShape,
    /// Origin position in the link frame.
    pub xyz: [f32; 3],
    /// Origin rotation in the link frame, quaternion x, y, z, w.
    pub quat: [f32; 4],
    /// RGBA in 0..1, from an inline `<material><color>`.
    pub rgba: Option<[f32; 4]>,
}

/// A link's name and visuals.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkVisuals {
    /// URDF link name.
    pub name: String,
    /// Its visuals.
    pub visuals: Vec<Visual>,
}

/// URDF `rpy` (fixed axes x, then y, then z) as a quaternion x, y, z, w.
pub fn rpy_to_quat(rpy: [f64; 3]) -> [f32; 4] {
    let (sr, cr) = (rpy[0] * 0.5).sin_cos();
    let (sp, cp) = (rpy[1] * 0.5).sin_cos();
    let (sy, cy) = (rpy[2] * 0.5).sin_cos();
    [
        (sr * cp * cy - cr * sp * sy) as f32,
        (cr * sp * cy + sr * cp * sy) as f32,
        (cr * cp * sy - sr * sp * cy) as f32,
        (cr * cp * cy + sr * sp * sy) as f32,
    ]
}

fn visuals_of(link: &rapier3d_urdf::urdf_rs::Link, mesh_dir: &Path) -> LinkVisuals {
    use rapier3d_urdf::urdf_rs::Geometry;
    let visuals = link
        .visual
        .iter()
        .map(|v| {
            let shape = match &v.geometry {
                Geometry::Box { size } => VisualShape::Box {
                    size: [size[0] as f32, size[1] as f32, size[2] as f32],
                },
                Geometry::Cylinder { radius, length } => VisualShape::Cylinder {
                    radius: *radius as f32,
                    length: *length as f32,
                },
                Geometry::Capsule { radius, length } => VisualShape::Capsule {
                    radius: *radius as f32,
                    length: *length as f32,
                },
                Geometry::Sphere { radius } => VisualShape::Sphere {
                    radius: *radius as f32,
                },
                Geometry::Mesh { filename, scale } => VisualShape::Mesh {
                    filename: filename.clone(),
                    path: mesh_dir.join(filename),
                    scale: scale
                        .as_ref()
                        .map_or([1.0; 3], |s| [s[0] as f32, s[1] as f32, s[2] as f32]),
                },
            };
            let o = &v.origin;
            Visual {
                shape,
                xyz: [o.xyz[0] as f32, o.xyz[1] as f32, o.xyz[2] as f32],
                quat: rpy_to_quat(*o.rpy),
                rgba: v.material.as_ref().and_then(|m| m.color.as_ref()).map(|c| {
                    [
                        c.rgba[0] as f32,
                        c.rgba[1] as f32,
                        c.rgba[2] as f32,
                        c.rgba[3] as f32,
                    ]
                }),
            }
        })
        .collect();
    LinkVisuals {
        name: link.name.clone(),
        visuals,
    }
}

/// What is wrong with `[robot] feet`, `knees` and `penalised`: a name that
/// is not a link (listing the links that collide), a foot or penalised
/// link with no collision shape (it could never touch the ground), the
/// base in any list, or a link that is both a foot and a knee.
fn description_problems(
    template: &UrdfRobot,
    urdf: &rapier3d_urdf::urdf_rs::Robot,
    root_link: usize,
    cfg: &RobotConfig,
) -> Vec<String> {
    let name = |i: usize| urdf.links[template.links[i].urdf_link_index].name.as_str();
    let colliding: Vec<&str> = (0..template.links.len())
        .filter(|&i| !template.links[i].colliders.is_empty())
        .map(name)
        .collect();
    let mut problems = Vec::new();
    for (field, names) in [
        ("feet", &cfg.feet),
        ("knees", &cfg.knees),
        ("penalised", &cfg.penalised),
    ] {
        for n in names {
            match (0..template.links.len()).find(|&i| name(i) == n) {
                None => problems.push(format!(
                    "`robot.{field}`: `{n}` is not a link; the links with collision shapes: {}",
                    colliding.join(", ")
                )),
                Some(i) if i == root_link => problems.push(format!(
                    "`robot.{field}`: `{n}` is the base (its ground contact always ends an episode)"
                )),
                Some(i) if field != "knees" && template.links[i].colliders.is_empty() => problems
                    .push(format!(
                        "`robot.{field}`: `{n}` has no collision shape, so it could never touch the ground"
                    )),
                Some(_) if field == "knees" && cfg.feet.contains(n) => problems.push(format!(
                    "`{n}` is in both `robot.feet` and `robot.knees`"
                )),
                Some(_) => {}
            }
        }
    }
    problems
}

/// What is wrong with the `<collision>` elements: as errors, mesh files
/// that are missing and links whose elements made no shape at all; as
/// warnings, shapes of no size (they load, and collide with nothing).
fn collision_problems(
    template: &UrdfRobot,
    urdf: &rapier3d_urdf::urdf_rs::Robot,
    mesh_dir: &Path,
) -> (Vec<String>, Vec<String>) {
    use rapier3d_urdf::urdf_rs::Geometry;
    let mut problems = Vec::new();
    let mut warnings = Vec::new();
    for l in &template.links {
        let link = &urdf.links[l.urdf_link_index];
        let mut found = 0;
        for (k, c) in link.collision.iter().enumerate() {
            let at = format!("link `{}` <collision> {k}", link.name);
            let positive = |x: f64| x.is_finite() && x > 0.0;
            match &c.geometry {
                // An all-zero box is a `<collision>` without a shape; the
                // loader skips it, and so do we.
                Geometry::Box { size } if size.iter().all(|&x| x == 0.0) => continue,
                Geometry::Box { size } if !size.iter().all(|&x| positive(x)) => warnings.push(
                    format!("{at}: box of size {:?} collides with nothing", size.0),
                ),
                Geometry::Sphere { radius } if !positive(*radius) => warnings.push(format!(
                    "{at}: sphere of radius {radius} collides with nothing"
                )),
                Geometry::Cylinder { radius, length } | Geometry::Capsule { radius, length }
                    if !positive(*radius) || length.is_nan() || *length < 0.0 =>
                {
                    warnings.push(format!(
                        "{at}: radius {radius}, length {length} collides with nothing"
                    ))
                }
                Geometry::Mesh { filename, .. } if !mesh_dir.join(filename).is_file() => problems
                    .push(format!(
                        "{at}: mesh `{filename}` not found at {}",
                        mesh_dir.join(filename).display()
                    )),
                _ => found += 1,
            }
        }
        if found > 0 && l.colliders.is_empty() {
            problems.push(format!(
                "link `{}`: its <collision> elements made no shape (an unreadable or unsupported mesh? STL, OBJ and Collada load)",
                link.name
            ));
        }
    }
    (problems, warnings)
}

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

    /// Inserts one copy of the robot into `world` with the root at `base`,
    /// with the collision groups of `slot` ([`slot_groups`]).
    pub fn spawn(
        &self,
        world: &mut PhysicsWorld,
        model: JointModel,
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
        let spec = |i: usize| &self.joints[i];
        // Configure every actuated joint's motor before insertion; under
        // the explicit law a joint has none (a motor row would keep it out
        // of the solver's SIMD lanes).
        let motors = self.config.pd_law == PdLaw::Implicit;
        for (a, &k) in self.joint_index.iter().enumerate().filter(|_| motors) {
            let data = &mut robot.joints[k].joint;
            data.set_motor_model(JointAxis::AngX, MotorModel::ForceBased);
            data.set_motor_max_force(JointAxis::AngX, spec(a).effort);
            data.set_motor_position(
                JointAxis::AngX,
                spec(a).default_pos,
                self.config.kp,
                self.config.kd,
            );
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
            .map(|(&k, &(frame1, frame2))| ActuatedJoint {
                handle: handles[k],
                body1: ends[k].0,
                body2: ends[k].1,
                frame1,
                frame2,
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

#[derive(Debug, Clone, Copy)]
enum JointHandleKind {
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

/// The joint whose motor drives an actuated joint, in either formulation.
fn motor_mut(world: &mut PhysicsWorld, handle: JointHandleKind) -> Option<&mut GenericJoint> {
    match handle {
        JointHandleKind::Impulse(h) => world.impulse_joints.get_mut(h, false).map(|j| &mut j.data),
        JointHandleKind::Multibody(h) => world
            .multibody_joints
            .get_mut(h)
            .and_then(|(mb, link_id)| mb.link_mut(link_id))
            .map(|link| &mut link.joint.data),
    }
}

#[derive(Debug, Clone)]
struct ActuatedJoint {
    handle: JointHandleKind,
    body1: RigidBodyHandle,
    body2: RigidBodyHandle,
    frame1: Pose,
    frame2: Pose,
}

/// One robot inside one world.
#[derive(Debug, Clone)]
pub struct RobotHandles {
    /// The root (base) body.
    pub base: RigidBodyHandle,
    /// The base's first collider (base contact ends an episode).
    pub base_collider: ColliderHandle,
    /// Every collider of the robot.
    pub colliders: Vec<ColliderHandle>,
    /// Every link body, in template order.
    pub bodies: Vec<RigidBodyHandle>,
    joints: Vec<ActuatedJoint>,
    stance: Vec<Pose>,
    default_pos: Vec<f32>,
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
            if let Some(data) = motor_mut(world, j.handle) {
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
            if let Some(data) = motor_mut(world, j.handle) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pup_has_twelve_joints_and_realistic_mass() {
        let m = RobotModel::load(&RobotConfig::default(), 1.0).unwrap();
        assert_eq!(m.num_joints(), 12);
        assert!((10.0..=15.0).contains(&m.mass), "mass {}", m.mass);
        let names: Vec<_> = m.joints.iter().take(3).map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["fl_hip", "fl_thigh", "fl_calf"]);
        assert!(m
            .joints
            .iter()
            .all(|j| j.effort > 0.0 && j.lower < j.default_pos && j.default_pos < j.upper));
    }

    #[test]
    fn bad_urdf_is_refused_with_file_name() {
        let cfg = RobotConfig::default();
        let e = RobotModel::from_urdf_str(
            "<robot name='x'><link",
            Path::new("bad.urdf"),
            Path::new("."),
            &cfg,
            1.0,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("bad.urdf") && e.contains("does not parse"),
            "{e}"
        );
        let no_joints = "<robot name='x'><link name='a'><collision><geometry><box size='1 1 1'/></geometry></collision></link></robot>";
        let e =
            RobotModel::from_urdf_str(no_joints, Path::new("flat.urdf"), Path::new("."), &cfg, 1.0)
                .unwrap_err()
                .to_string();
        assert!(
            e.contains("flat.urdf") && e.contains("no revolute joints"),
            "{e}"
        );
    }

    #[test]
    fn q0_for_a_missing_joint_names_the_field() {
        let mut cfg = RobotConfig::default();
        cfg.default_joint_pos.insert("tail".into(), 0.0);
        let e = RobotModel::load(&cfg, 1.0).unwrap_err().to_string();
        assert!(e.contains("robot.default_joint_pos.tail"), "{e}");
    }

    /// A base and two legs; `knee_effort` is the second joint's limit.
    fn two_legs(knee_effort: &str) -> String {
        let link = |name: &str| {
            format!("<link name='{name}'><inertial><mass value='1'/><inertia ixx='0.01' iyy='0.01' izz='0.01' ixy='0' ixz='0' iyz='0'/></inertial><collision><geometry><box size='0.1 0.1 0.1'/></geometry></collision></link>")
        };
        let joint = |name: &str, child: &str, effort: &str| {
            format!("<joint name='{name}' type='revolute'><parent link='base'/><child link='{child}'/><axis xyz='0 1 0'/><limit lower='-1' upper='1' effort='{effort}' velocity='10'/></joint>")
        };
        format!(
            "<robot name='two'>{}{}{}{}{}</robot>",
            link("base"),
            link("a"),
            link("b"),
            joint("hip", "a", "5"),
            joint("knee", "b", knee_effort)
        )
    }

    fn load_two(text: &str, cfg: &RobotConfig) -> Result<RobotModel, SimError> {
        RobotModel::from_urdf_str(text, Path::new("two.urdf"), Path::new("."), cfg, 1.0)
    }

    #[test]
    fn another_robot_inherits_no_pup_stance_and_every_problem_is_named_at_once() {
        let cfg = RobotConfig {
            urdf: Some("two.urdf".into()),
            ..RobotConfig::default()
        };
        let e = load_two(&two_legs("0"), &cfg).err().unwrap().to_string();
        for part in [
            "two.urdf",
            "joint(s) knee have no positive <limit effort>",
            "[robot.effort_limits]",
            "no angle for joint(s) hip, knee",
        ] {
            assert!(e.contains(part), "missing {part:?} in: {e}");
        }
        assert!(!e.contains("fl_calf"), "the pup's joints leak: {e}");
        let mut fixed = cfg.clone();
        fixed.effort_limits.insert("knee".into(), 7.0);
        fixed.default_joint_pos.insert("hip".into(), 0.2);
        fixed.default_joint_pos.insert("knee".into(), 2.0);
        fixed.default_joint_pos.insert("tail".into(), 0.0);
        let e = load_two(&two_legs("0"), &fixed).err().unwrap().to_string();
        assert!(
            e.contains("`robot.default_joint_pos.tail`: no such joint; joints: hip, knee")
                && e.contains(
                    "`robot.default_joint_pos.knee`: 2 is outside the joint's limits [-1, 1]"
                ),
            "{e}"
        );
        fixed.default_joint_pos.remove("tail");
        fixed.default_joint_pos.insert("knee".into(), -0.4);
        let m = load_two(&two_legs("0"), &fixed).unwrap();
        let efforts: Vec<f32> = m.joints.iter().map(|j| j.effort).collect();
        assert_eq!(efforts, [5.0, 7.0], "the config supplies the missing limit");
        assert_eq!(m.joints[1].default_pos, -0.4);
    }

    #[test]
    fn feet_and_knees_named_in_the_config_replace_the_guess_and_bad_names_are_errors() {
        let mut cfg = RobotConfig {
            urdf: Some("two.urdf".into()),
            default_joint_pos: [("hip".to_string(), 0.0), ("knee".to_string(), 0.0)].into(),
            ..RobotConfig::default()
        };
        let guessed = load_two(&two_legs("5"), &cfg).unwrap();
        let names = |m: &RobotModel, l: Vec<usize>| -> Vec<String> {
            l.iter().map(|&i| m.link_name(i).to_string()).collect()
        };
        assert_eq!(names(&guessed, guessed.feet()), ["a", "b"]);
        assert!(guessed.kneeling_links().is_empty());
        assert_eq!(guessed.described(), (false, false));
        cfg.feet = vec!["b".into()];
        cfg.knees = vec!["a".into()];
        let given = load_two(&two_legs("5"), &cfg).unwrap();
        assert_eq!(names(&given, given.feet()), ["b"]);
        assert_eq!(names(&given, given.kneeling_links()), ["a"]);
        assert_eq!(given.described(), (true, true));
        cfg.feet = vec!["paw".into(), "base".into()];
        cfg.knees = vec!["b".into(), "paw".into()];
        cfg.feet.push("b".into());
        let e = load_two(&two_legs("5"), &cfg).err().unwrap().to_string();
        for part in [
            "`robot.feet`: `paw` is not a link; the links with collision shapes: base, a, b",
            "`robot.feet`: `base` is the base",
            "`robot.knees`: `paw` is not a link",
            "`b` is in both `robot.feet` and `robot.knees`",
        ] {
            assert!(e.contains(part), "missing {part:?} in: {e}");
        }
    }

    #[test]
    fn a_missing_mesh_is_named_and_a_shape_of_no_size_is_a_warning() {
        let cfg = RobotConfig {
            urdf: Some("two.urdf".into()),
            default_joint_pos: [("hip".to_string(), 0.0), ("knee".to_string(), 0.0)].into(),
            ..RobotConfig::default()
        };
        let text = two_legs("5")
            .replacen(
                "<box size='0.1 0.1 0.1'/>",
                "<mesh filename='meshes/gone.stl'/>",
                2,
            )
            .replace("<link name='b'><inertial>", "<link name='b'><collision><geometry><sphere radius='0'/></geometry></collision><inertial>");
        let e = load_two(&text, &cfg).err().unwrap().to_string();
        assert!(
            e.contains("link `base` <collision> 0: mesh `meshes/gone.stl` not found")
                && e.contains("link `a` <collision> 0: mesh")
                && e.contains("the root (base) link `base` has no collision shape"),
            "{e}"
        );
        let m = load_two(&two_legs("5").replace("<link name='b'><inertial>", "<link name='b'><collision><geometry><sphere radius='0'/></geometry></collision><inertial>"), &cfg).unwrap();
        assert_eq!(
            m.warnings,
            ["link `b` <collision> 0: sphere of radius 0 collides with nothing"]
        );
    }

    #[test]
    fn the_embedded_pup_keeps_its_stance_for_joints_not_named() {
        let mut cfg = RobotConfig::default();
        cfg.default_joint_pos.insert("fl_calf".into(), -1.4);
        let m = RobotModel::load(&cfg, 1.0).unwrap();
        let q0 = |name: &str| {
            m.joints
                .iter()
                .find(|j| j.name == name)
                .unwrap()
                .default_pos
        };
        assert_eq!(q0("fl_calf"), -1.4);
        assert_eq!(q0("fr_calf"), -1.5);
        assert_eq!(q0("rl_thigh"), 1.0);
    }

    #[test]
    fn spawned_stance_reads_back_q0_in_both_models() {
        let m = RobotModel::load(&RobotConfig::default(), 1.0).unwrap();
        for model in [JointModel::Impulse, JointModel::Multibody] {
            let mut world = PhysicsWorld::new();
            let base = Pose::from_translation(Vector::new(0.0, 0.0, 1.0));
            let r = m.spawn(&mut world, model, base, 0);
            world.step();
            let mut q = vec![0.0; 12];
            let mut qd = vec![0.0; 12];
            r.read_joints(&world, &mut q, &mut qd);
            for (qi, j) in q.iter().zip(&m.joints) {
                assert!(
                    (qi - j.default_pos).abs() < 0.02,
                    "{model:?} {}: {qi} vs {}",
                    j.name,
                    j.default_pos
                );
            }
        }
    }
}
