//! Convex decompositions of collision meshes (`mesh_collision =
//! "convex_decomposition"`), worked out once per mesh: V-HACD took ~3 s of
//! every process that loaded the Mini Cheetah (13 meshes, of 4 files), so a
//! decomposition is kept in memory for the process, by the mesh's geometry
//! (a file used by four legs is decomposed once), and on disk for the next
//! process ([`crate::disk_cache`]).

use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use rapier3d::prelude::*;

use crate::disk_cache;

/// The file format's first bytes, with its version.
const MAGIC: &[u8; 8] = b"PGCDv1\n\0";

/// Decompositions made or read in this process, by [`key`].
fn memo() -> &'static Mutex<HashMap<u64, SharedShape>> {
    static MEMO: OnceLock<Mutex<HashMap<u64, SharedShape>>> = OnceLock::new();
    MEMO.get_or_init(Default::default)
}

/// The convex decomposition of the triangle mesh (`vertices`, `indices`),
/// as [`SharedShape::convex_decomposition`] makes it: a compound of convex
/// parts. From memory when this process made it before, else from the disk
/// cache, else made (and kept in both).
pub fn convex_decomposition(vertices: &[Vector], indices: &[[u32; 3]]) -> SharedShape {
    memoised(disk_cache::dir().as_deref(), vertices, indices)
}

/// [`convex_decomposition`] with the disk cache in `dir`.
fn memoised(dir: Option<&Path>, vertices: &[Vector], indices: &[[u32; 3]]) -> SharedShape {
    let key = key(vertices, indices);
    if let Some(shape) = memo().lock().expect("memo lock").get(&key) {
        return shape.clone();
    }
    let (shape, _) = on_disk(dir, key, vertices, indices);
    memo().lock().expect("memo lock").insert(key, shape.clone());
    shape
}

/// The mesh's key: its vertices' bits, its triangles and this binary (a
/// rebuilt parry may decompose differently).
fn key(vertices: &[Vector], indices: &[[u32; 3]]) -> u64 {
    let mut h = std::hash::DefaultHasher::new();
    for v in vertices {
        [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()].hash(&mut h);
    }
    indices.hash(&mut h);
    disk_cache::stamp_binary(&mut h);
    h.finish()
}

/// The cache file for `key` in `dir`.
fn file_for(dir: &Path, key: u64) -> PathBuf {
    dir.join(format!("decomposition-{key:016x}.bin"))
}

/// The decomposition read from `dir`'s file for `key`, or made and written
/// there; and the file, when it was read.
fn on_disk(
    dir: Option<&Path>,
    key: u64,
    vertices: &[Vector],
    indices: &[[u32; 3]],
) -> (SharedShape, Option<PathBuf>) {
    let file = dir.map(|d| file_for(d, key));
    if let Some(f) = &file {
        if let Some(shape) = std::fs::read(f).ok().as_deref().and_then(decode) {
            return (shape, file);
        }
    }
    let shape = SharedShape::convex_decomposition(vertices, indices);
    if let (Some(f), Some(bytes)) = (&file, encode(&shape)) {
        disk_cache::write_atomically(f, &bytes);
    }
    (shape, None)
}

/// The parts' points: [`MAGIC`], the part count, then per part its point
/// count and points (little-endian u32s and f32s). Each part is rebuilt as
/// the convex hull of its points, which is the part. `None` for a shape
/// that is not a compound of convex polyhedra at the origin.
fn encode(shape: &SharedShape) -> Option<Vec<u8>> {
    let parts = shape.as_compound()?.shapes();
    let mut out = MAGIC.to_vec();
    out.extend((parts.len() as u32).to_le_bytes());
    for (pose, part) in parts {
        if *pose != Pose::IDENTITY {
            return None;
        }
        let points = part.as_convex_polyhedron()?.points();
        out.extend((points.len() as u32).to_le_bytes());
        for p in points {
            for c in [p.x, p.y, p.z] {
                out.extend(c.to_le_bytes());
            }
        }
    }
    Some(out)
}

/// The shape [`encode`] wrote, or `None` for anything else (a truncated
/// or foreign file is made again, not trusted).
fn decode(bytes: &[u8]) -> Option<SharedShape> {
    let mut rest = bytes.strip_prefix(MAGIC.as_slice())?;
    let u32_le = |rest: &mut &[u8]| -> Option<u32> {
        let (head, tail) = rest.split_first_chunk::<4>()?;
        *rest = tail;
        Some(u32::from_le_bytes(*head))
    };
    let count = u32_le(&mut rest)? as usize;
    let mut parts = Vec::with_capacity(count.min(4096));
    for _ in 0..count {
        let n = u32_le(&mut rest)? as usize;
        let len = n.checked_mul(12)?;
        if rest.len() < len {
            return None;
        }
        let (data, tail) = rest.split_at(len);
        rest = tail;
        let points: Vec<Vector> = data
            .chunks_exact(12)
            .map(|c| {
                let f = |i: usize| f32::from_le_bytes(c[i..i + 4].try_into().expect("4 bytes"));
                Vector::new(f(0), f(4), f(8))
            })
            .collect();
        if points.iter().any(|p| !p.is_finite()) {
            return None;
        }
        parts.push((Pose::IDENTITY, SharedShape::convex_hull(&points)?));
    }
    (rest.is_empty() && !parts.is_empty()).then(|| SharedShape::compound(parts))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An L-shaped prism: concave, so V-HACD splits it.
    fn l_prism() -> (Vec<Vector>, Vec<[u32; 3]>) {
        let outline = [
            (0.0, 0.0),
            (2.0, 0.0),
            (2.0, 1.0),
            (1.0, 1.0),
            (1.0, 2.0),
            (0.0, 2.0),
        ];
        let mut v: Vec<Vector> = outline
            .iter()
            .map(|&(x, y)| Vector::new(x, y, 0.0))
            .collect();
        v.extend(outline.iter().map(|&(x, y)| Vector::new(x, y, 0.5)));
        let n = outline.len() as u32;
        // Caps as fans from vertex 0 (the L's corner sees every edge), and
        // two triangles per side wall, all wound outwards.
        let mut t = Vec::new();
        for i in 1..n - 1 {
            t.push([0, i + 1, i]);
            t.push([n, n + i, n + i + 1]);
        }
        for i in 0..n {
            let j = (i + 1) % n;
            t.push([i, j, n + j]);
            t.push([i, n + j, n + i]);
        }
        (v, t)
    }

    fn aabb(shape: &SharedShape) -> (Vector, Vector) {
        let b = shape.compute_local_aabb();
        (b.mins, b.maxs)
    }

    #[test]
    fn a_decomposition_is_kept_on_disk_and_read_back_whole() {
        let dir = tempfile::tempdir().unwrap();
        let (v, t) = l_prism();
        let key = key(&v, &t);
        let (made, read) = on_disk(Some(dir.path()), key, &v, &t);
        assert!(read.is_none(), "nothing was kept yet");
        let parts = made.as_compound().unwrap().shapes().len();
        assert!(parts >= 2, "an L is concave: {parts} part(s)");
        let (again, read) = on_disk(Some(dir.path()), key, &v, &t);
        assert_eq!(read, Some(file_for(dir.path(), key)));
        assert_eq!(again.as_compound().unwrap().shapes().len(), parts);
        assert_eq!(aabb(&again), aabb(&made));
        for ((_, a), (_, b)) in made
            .as_compound()
            .unwrap()
            .shapes()
            .iter()
            .zip(again.as_compound().unwrap().shapes())
        {
            let (a, b) = (
                a.as_convex_polyhedron().unwrap(),
                b.as_convex_polyhedron().unwrap(),
            );
            assert_eq!(a.points().len(), b.points().len());
        }
    }

    #[test]
    fn a_damaged_file_is_made_again_and_rewritten() {
        let dir = tempfile::tempdir().unwrap();
        let (v, t) = l_prism();
        let key = key(&v, &t);
        let file = file_for(dir.path(), key);
        let (made, _) = on_disk(Some(dir.path()), key, &v, &t);
        let whole = std::fs::read(&file).unwrap();
        for damaged in [
            whole[..whole.len() - 5].to_vec(),
            b"not a decomposition".to_vec(),
            [whole.as_slice(), &[0]].concat(),
        ] {
            std::fs::write(&file, &damaged).unwrap();
            assert!(decode(&damaged).is_none());
            let (shape, read) = on_disk(Some(dir.path()), key, &v, &t);
            assert!(read.is_none(), "a damaged file was trusted");
            assert_eq!(aabb(&shape), aabb(&made));
            assert_eq!(std::fs::read(&file).unwrap(), whole, "not rewritten");
        }
    }

    #[test]
    fn one_mesh_is_decomposed_once_per_process() {
        let dir = tempfile::tempdir().unwrap();
        let (v, t) = l_prism();
        let a = memoised(Some(dir.path()), &v, &t);
        std::fs::remove_dir_all(dir.path()).unwrap();
        let b = memoised(Some(dir.path()), &v, &t);
        assert!(std::sync::Arc::ptr_eq(&a.0, &b.0), "made twice");
        // Another mesh is another key.
        let moved: Vec<Vector> = v.iter().map(|p| *p + Vector::X).collect();
        assert_ne!(key(&moved, &t), key(&v, &t));
    }
}
