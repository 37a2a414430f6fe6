//! The links' visuals, read from the URDF's `<visual>` elements for
//! viewers (the physics never sees them).

use std::path::{Path, PathBuf};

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

pub(super) fn visuals_of(link: &rapier3d_urdf::urdf_rs::Link, mesh_dir: &Path) -> LinkVisuals {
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
