//! How the world is simulated (`[physics]`): joints, the PD law's place,
//! mesh collision, the solver, pups per world.

use serde::{Deserialize, Serialize};

/// How the robot's joints are simulated (see docs/performance.md
/// for the measurement behind the default).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum JointModel {
    /// Maximal coordinates, joints as constraints: fast, small drift.
    #[default]
    Impulse,
    /// Reduced coordinates (Featherstone): exact joints, slower.
    Multibody,
}

/// Where the PD law `τ = clip(Kp·(q* − q) − Kd·q̇, ±effort)` is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PdLaw {
    /// Inside rapier's joint motors (force-based): implicit in the solver,
    /// but rapier solves a joint with a motor only in scalar form.
    #[default]
    Implicit,
    /// By pedigree before every physics step, as equal and opposite
    /// torques on each joint's two bodies (legged_gym's way): no motor
    /// rows, so the joints can share the solver's SIMD lanes. Impulse
    /// joints only.
    Explicit,
}

impl PdLaw {
    pub(crate) fn is_implicit(&self) -> bool {
        *self == PdLaw::Implicit
    }
}

/// How a mesh in a URDF `<collision>` becomes a collision shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MeshCollision {
    /// Its convex hull: one convex shape, cheap against the terrain.
    #[default]
    ConvexHull,
    /// A convex decomposition (V-HACD): closer to a concave mesh, slower to
    /// collide, and slow to make, so made once per mesh and kept on disk
    /// (`pedigree_sim::decomposition`).
    ConvexDecomposition,
    /// Its oriented bounding box.
    Box,
    /// The triangles as they are: exact, and the slowest against a
    /// heightfield.
    TriMesh,
}

/// Rapier's PGS iterations per solver iteration: a count, or `"auto"`,
/// chosen when the env is built: the embedded pup's 8 (measured, and
/// fastest), for another robot the fewest of 8, 16 and 32 with which it
/// holds its default pose (`pedigree_sim::solver`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PgsIterations {
    /// Chosen per robot when the env is built.
    #[default]
    Auto,
    /// This many.
    Count(u32),
}

impl PgsIterations {
    /// The count; `"auto"` not yet chosen counts as the pup's 8.
    pub fn count(self) -> u32 {
        match self {
            PgsIterations::Auto => PgsIterations::PUP,
            PgsIterations::Count(n) => n,
        }
    }

    /// What `"auto"` is for the embedded pup.
    pub const PUP: u32 = 8;
}

impl std::fmt::Display for PgsIterations {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PgsIterations::Auto => write!(f, "auto"),
            PgsIterations::Count(n) => write!(f, "{n}"),
        }
    }
}

impl Serialize for PgsIterations {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            PgsIterations::Auto => s.serialize_str("auto"),
            PgsIterations::Count(n) => s.serialize_u32(*n),
        }
    }
}

impl<'de> Deserialize<'de> for PgsIterations {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = PgsIterations;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "a count of iterations or \"auto\"")
            }
            fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<PgsIterations, E> {
                u32::try_from(n)
                    .map(PgsIterations::Count)
                    .map_err(|_| E::custom(format!("{n} iterations is too many")))
            }
            fn visit_i64<E: serde::de::Error>(self, n: i64) -> Result<PgsIterations, E> {
                u64::try_from(n)
                    .map_err(|_| E::custom(format!("{n} iterations: the count must be positive")))
                    .and_then(|n| self.visit_u64(n))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<PgsIterations, E> {
                match v {
                    "auto" => Ok(PgsIterations::Auto),
                    _ => Err(E::custom(format!(
                        "`{v}` is neither a count of iterations nor \"auto\""
                    ))),
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// Physics stepping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// Physics time step, s.
    pub dt: f32,
    /// Physics steps per policy step.
    pub decimation: u32,
    /// Rapier solver iterations (substeps) per physics step.
    pub solver_iterations: u32,
    /// Rapier PGS iterations inside each solver iteration, or `"auto"`
    /// (the default): see [`PgsIterations`].
    pub pgs_iterations: PgsIterations,
    /// Joint formulation.
    pub joint_model: JointModel,
    /// Friction coefficient of feet and ground.
    pub friction: f32,
    /// Pups that share one rapier world (1 to [`MAX_PUPS_PER_WORLD`]),
    /// each on its own terrain collider, kept apart by collision groups.
    /// Packed, their joints fill the solver's SIMD lanes (rapier batches a
    /// colour of joints only from 64 up, and never a joint with a motor, so
    /// packing pays with `robot.pd_law = "explicit"` or `motors_apart`).
    /// `num_envs` must be a multiple of it. Not written when 1, so stored
    /// configs read back as they were.
    #[serde(skip_serializing_if = "is_one")]
    pub pups_per_world: u32,
    /// Under the implicit PD law, each actuated joint's motor on a rapier
    /// joint of its own between the same two bodies (no locked axes, the
    /// motor alone) instead of on the hinge. The law and its solve are the
    /// same; the hinge (its locked axes and limit) then has no motor, so
    /// with `pups_per_world` ≥ 13 it goes to the solver's SIMD lanes while
    /// the motors stay scalar, one row each (docs/performance.md). Impulse
    /// joints and the implicit law only. Not written when false, so stored
    /// configs read back as they were.
    #[serde(skip_serializing_if = "is_false")]
    pub motors_apart: bool,
}

/// The most pups one world holds: each needs two of rapier's 32 collision
/// group bits (its robot's and its terrain's).
pub const MAX_PUPS_PER_WORLD: u32 = 16;

fn is_one(n: &u32) -> bool {
    *n == 1
}

fn is_false(b: &bool) -> bool {
    !*b
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        PhysicsConfig {
            dt: 0.005,
            decimation: 4,
            // One substep of eight PGS iterations: as stable as four substeps
            // for impulse joints and ~25% cheaper (docs/performance.md).
            solver_iterations: 1,
            pgs_iterations: PgsIterations::Auto,
            joint_model: JointModel::Impulse,
            friction: 1.0,
            pups_per_world: 1,
            motors_apart: false,
        }
    }
}
