//! What is wrong with a robot: its URDF's collision elements and the
//! config's link lists, every problem named at once.

use std::path::Path;

use pedigree_proto::RobotConfig;
use rapier3d_urdf::UrdfRobot;

/// What is wrong with `[robot] feet`, `knees` and `penalised`: a name that
/// is not a link (listing the links that collide), a foot or penalised
/// link with no collision shape (it could never touch the ground), the
/// base in any list, or a link that is both a foot and a knee.
pub(super) fn description_problems(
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
pub(super) fn collision_problems(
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
