//! Mesh visuals for the page. Each mesh file a robot's `<visual>`s name is
//! loaded once (mesh-loader, the loader rapier3d-urdf uses: STL, OBJ,
//! Collada), scaled, welded and, when the robot's meshes together hold
//! more than [`TRIANGLE_BUDGET`] triangles, simplified by meshoptimizer so
//! the self-contained page stays small (≈ 25 bytes of JSON per triangle).

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Triangles the page embeds for all of a robot's meshes together (≈ 1 MB
/// of `episode.json`): enough for a recognisable body, small enough to
/// copy a recording around and to draw in software WebGL.
pub const TRIANGLE_BUDGET: usize = 40_000;

/// No mesh is simplified below this many triangles, however small its
/// share of the budget.
const MIN_TRIANGLES: usize = 200;

/// One mesh file as the page draws it, shared by every visual naming it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeshData {
    /// The file, as the URDF names it.
    pub file: String,
    /// The URDF's scale, applied to `positions`.
    pub scale: [f32; 3],
    /// Triangles in the file, before simplification.
    pub source_triangles: usize,
    /// x, y, z per vertex in the visual's frame, m.
    pub positions: Vec<f32>,
    /// Three vertex indices per triangle (counter-clockwise seen from outside).
    pub indices: Vec<u32>,
}

impl MeshData {
    /// Triangles as drawn.
    pub fn triangles(&self) -> usize {
        self.indices.len() / 3
    }

    /// What is wrong with the arrays, if anything.
    pub fn problem(&self) -> Option<String> {
        if !self.positions.len().is_multiple_of(3) {
            return Some(format!(
                "{} position values, not a multiple of 3",
                self.positions.len()
            ));
        }
        if !self.indices.len().is_multiple_of(3) {
            return Some(format!(
                "{} indices, not a multiple of 3",
                self.indices.len()
            ));
        }
        let vertices = self.positions.len() / 3;
        if let Some(&i) = self.indices.iter().find(|&&i| i as usize >= vertices) {
            return Some(format!("index {i} for {vertices} vertices"));
        }
        if !self.positions.iter().all(|x| x.is_finite()) {
            return Some("a position that is not finite".into());
        }
        None
    }
}

/// A mesh as loaded: welded vertices and triangles.
#[derive(Debug, Clone)]
pub struct Loaded {
    positions: Vec<[f32; 3]>,
    indices: Vec<u32>,
}

impl Loaded {
    /// How many triangles the mesh has.
    pub fn triangles(&self) -> usize {
        self.indices.len() / 3
    }
}

/// Loads `path` (every mesh in the file merged into one), scales it and
/// welds vertices that share a position (OBJ and STL repeat them per face),
/// which simplification needs to see the surface as connected. The error
/// says why the file cannot be drawn.
pub fn load(path: &Path, scale: [f32; 3]) -> Result<Loaded, String> {
    if !path.is_file() {
        return Err(format!("mesh file {} not found", path.display()));
    }
    let scene = mesh_loader::Loader::default()
        .merge_meshes(true)
        .load(path)
        .map_err(|e| format!("cannot read mesh {}: {e}", path.display()))?;
    let mut positions = Vec::new();
    let mut indices = Vec::new();
    for m in &scene.meshes {
        let first = positions.len() as u32;
        positions.extend(
            m.vertices
                .iter()
                .map(|v| [v[0] * scale[0], v[1] * scale[1], v[2] * scale[2]]),
        );
        indices.extend(m.faces.iter().flat_map(|f| f.map(|i| first + i)));
    }
    if indices.is_empty() {
        return Err(format!("mesh {} has no triangles", path.display()));
    }
    if let Some(&i) = indices.iter().find(|&&i| i as usize >= positions.len()) {
        return Err(format!(
            "mesh {}: a face names vertex {i} of {}",
            path.display(),
            positions.len()
        ));
    }
    if !positions.iter().flatten().all(|x| x.is_finite()) {
        return Err(format!(
            "mesh {} has a vertex that is not finite",
            path.display()
        ));
    }
    let (count, remap) = meshopt::generate_vertex_remap(&positions, Some(&indices));
    let indices = meshopt::remap_index_buffer(Some(&indices), count, &remap);
    let positions = meshopt::remap_vertex_buffer(&positions, count, &remap);
    Ok(Loaded { positions, indices })
}

/// Each mesh's triangle target: all of it when the meshes fit the budget
/// together, else its share of the budget by its own size (at least
/// [`MIN_TRIANGLES`], never more than it has).
pub fn targets(triangles: &[usize], budget: usize) -> Vec<usize> {
    let total: usize = triangles.iter().sum();
    if total <= budget {
        return triangles.to_vec();
    }
    triangles
        .iter()
        .map(|&t| {
            let share = (budget as f64 * t as f64 / total as f64).floor() as usize;
            share.max(MIN_TRIANGLES).min(t)
        })
        .collect()
}

/// `mesh` with at most about `target` triangles: meshoptimizer's
/// topology-preserving simplifier first, its sloppy one when that stalls
/// (a mesh of many loose parts), then the vertices no triangle uses
/// dropped and positions rounded to 0.1 mm for a compact page.
pub fn fit(mesh: &Loaded, target: usize) -> (Vec<f32>, Vec<u32>) {
    let mut indices = mesh.indices.clone();
    if mesh.triangles() > target {
        let bytes: &[u8] = bytemuck::cast_slice(&mesh.positions);
        let adapter =
            meshopt::VertexDataAdapter::new(bytes, 12, 0).expect("positions are 12-byte vertices");
        // An error bound of 1 (the whole extent) lets it go as far as the
        // target asks.
        indices = meshopt::simplify(
            &mesh.indices,
            &adapter,
            target * 3,
            1.0,
            meshopt::SimplifyOptions::None,
            None,
        );
        if indices.len() > target * 3 * 11 / 10 {
            indices = meshopt::simplify_sloppy(&mesh.indices, &adapter, target * 3, 1.0, None);
        }
    }
    let positions = meshopt::optimize_vertex_fetch(&mut indices, &mesh.positions);
    let flat = positions
        .iter()
        .flatten()
        .map(|&x| (x * 1e4).round() / 1e4)
        .collect();
    (flat, indices)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube as an STL would give it: 12 triangles, 36 unshared
    /// vertices.
    fn cube_stl(dir: &Path) -> std::path::PathBuf {
        let corners = |i: usize| [(i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32];
        let faces = [
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        let mut text = String::from("solid cube\n");
        for f in faces {
            text.push_str(" facet normal 0 0 0\n  outer loop\n");
            for v in f {
                let c = corners(v);
                text.push_str(&format!("   vertex {} {} {}\n", c[0], c[1], c[2]));
            }
            text.push_str("  endloop\n endfacet\n");
        }
        text.push_str("endsolid cube\n");
        let path = dir.join("cube.stl");
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn a_mesh_is_welded_scaled_and_kept_whole_within_budget() {
        let dir = tempfile::tempdir().unwrap();
        let m = load(&cube_stl(dir.path()), [2.0, 1.0, 0.5]).unwrap();
        assert_eq!(m.triangles(), 12);
        assert_eq!(m.positions.len(), 8, "36 face corners weld into 8");
        let (positions, indices) = fit(&m, 1000);
        assert_eq!(indices.len(), 36);
        let max = |k: usize| {
            positions
                .iter()
                .skip(k)
                .step_by(3)
                .fold(f32::MIN, |a, &b| a.max(b))
        };
        assert_eq!([max(0), max(1), max(2)], [2.0, 1.0, 0.5]);
    }

    #[test]
    fn targets_share_the_budget_by_size_and_leave_small_meshes_whole() {
        assert_eq!(targets(&[100, 300], 1000), vec![100, 300]);
        assert_eq!(targets(&[90_000, 10_000], 10_000), vec![9_000, 1_000]);
        // A tiny mesh keeps what it has; a small share is raised to the floor.
        assert_eq!(targets(&[150, 1_000_000], 10_000), vec![150, 9_998]);
        assert_eq!(targets(&[5_000, 1_000_000], 10_000), vec![200, 9_950]);
    }

    #[test]
    fn a_missing_or_unreadable_mesh_says_which_and_why() {
        let dir = tempfile::tempdir().unwrap();
        let err = load(&dir.path().join("gone.stl"), [1.0; 3]).unwrap_err();
        assert!(
            err.contains("gone.stl") && err.contains("not found"),
            "{err}"
        );
        let bad = dir.path().join("bad.obj");
        std::fs::write(&bad, "v 0 0 0\nv 1 0 0\n").unwrap();
        let err = load(&bad, [1.0; 3]).unwrap_err();
        assert!(err.contains("bad.obj"), "{err}");
    }
}
