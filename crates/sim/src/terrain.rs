//! Heightfields from terrain genomes, generated deterministically, with
//! difficulty scaled as legged_gym scales its terrains.
//!
//! The map is a square of `size` metres centred on the spawn point, sampled
//! every `resolution` metres. A flat platform of [`PLATFORM_HALF`] around
//! the centre keeps spawns fair; "up"/"down" kinds are pyramids around it.

use std::f32::consts::FRAC_PI_2;

use pedigree_proto::config::MapConfig;
use pedigree_proto::{TerrainGenome, TerrainKind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::parry::utils::Array2;
use rapier3d::prelude::*;

/// Half side of the flat spawn platform, m.
pub const PLATFORM_HALF: f32 = 1.0;
/// Depth of the pit under stepping stones, m.
pub const PIT_DEPTH: f32 = 1.0;

/// A square grid of heights, row-major with y outer: `h[iy * n + ix]` at
/// `(x, y) = (-size/2 + ix·res, -size/2 + iy·res)`.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightMap {
    n: usize,
    resolution: f32,
    heights: Vec<f32>,
}

impl HeightMap {
    /// Points per side.
    pub fn points_per_side(&self) -> usize {
        self.n
    }

    /// Cell size, m.
    pub fn resolution(&self) -> f32 {
        self.resolution
    }

    /// Side length, m.
    pub fn size(&self) -> f32 {
        (self.n - 1) as f32 * self.resolution
    }

    /// Heights, row-major with y outer.
    pub fn heights(&self) -> &[f32] {
        &self.heights
    }

    /// Lowest and highest height.
    pub fn range(&self) -> (f32, f32) {
        self.heights
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &h| {
                (lo.min(h), hi.max(h))
            })
    }

    /// World coordinate of grid index `i` (either axis).
    pub fn coord(&self, i: usize) -> f32 {
        -0.5 * self.size() + i as f32 * self.resolution
    }

    /// Bilinear height at `(x, y)`, clamped to the map's edge.
    pub fn height_at(&self, x: f32, y: f32) -> f32 {
        let half = 0.5 * self.size();
        let last = (self.n - 1) as f32;
        let fx = ((x + half) / self.resolution).clamp(0.0, last);
        let fy = ((y + half) / self.resolution).clamp(0.0, last);
        let ix = (fx as usize).min(self.n - 2);
        let iy = (fy as usize).min(self.n - 2);
        let (tx, ty) = (fx - ix as f32, fy - iy as f32);
        let row = iy * self.n + ix;
        let h00 = self.heights[row];
        let h10 = self.heights[row + 1];
        let h01 = self.heights[row + self.n];
        let h11 = self.heights[row + self.n + 1];
        let a = h00 + (h10 - h00) * tx;
        let b = h01 + (h11 - h01) * tx;
        a + (b - a) * ty
    }

    /// A rapier heightfield collider of this map in a Z-up world. Parry's
    /// heightfield is Y-up with rows along local z, so the collider is turned
    /// +90° about x (local z becomes world −y) and rows are flipped to match.
    pub fn collider(&self) -> ColliderBuilder {
        let n = self.n;
        let mut column_major = vec![0.0; n * n];
        for i in 0..n {
            let iy = n - 1 - i;
            for j in 0..n {
                column_major[i + j * n] = self.heights[iy * n + j];
            }
        }
        let size = self.size();
        ColliderBuilder::heightfield(
            Array2::new(n, n, column_major),
            Vector::new(size, 1.0, size),
        )
        .rotation(Vector::new(FRAC_PI_2, 0.0, 0.0))
    }
}

/// Generates the heightmap of `genome` on `map`. Same inputs, same heights.
pub fn generate(genome: &TerrainGenome, map: &MapConfig) -> HeightMap {
    let n = (map.size / map.resolution).round() as usize + 1;
    let res = map.resolution;
    let half = 0.5 * (n - 1) as f32 * res;
    let d = genome.difficulty;
    let scale = genome.params.feature_scale;
    let mut rng = ChaCha8Rng::seed_from_u64(genome.seed);
    let shape = Shape::new(genome.kind, d, scale, half, &mut rng);
    let mut noise_rng = ChaCha8Rng::seed_from_u64(genome.seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut heights = Vec::with_capacity(n * n);
    for iy in 0..n {
        let y = -half + iy as f32 * res;
        for ix in 0..n {
            let x = -half + ix as f32 * res;
            let mut h = shape.height(x, y);
            if genome.params.noise > 0.0 {
                h += noise_rng.random_range(-genome.params.noise..=genome.params.noise);
            }
            heights.push(h);
        }
    }
    HeightMap {
        n,
        resolution: res,
        heights,
    }
}

/// The analytic shape of a terrain kind, with its random parts drawn.
enum Shape {
    Flat,
    Pyramid {
        slope: f32,
    },
    Stairs {
        step_height: f32,
        step_width: f32,
    },
    Rough {
        amplitude: f32,
        cell: f32,
        n: usize,
        half: f32,
        values: Vec<f32>,
    },
    Obstacles {
        blocks: Vec<([f32; 4], f32)>,
    },
    Stones {
        size: f32,
        gap: f32,
    },
}

impl Shape {
    fn new(kind: TerrainKind, d: f32, scale: f32, half: f32, rng: &mut ChaCha8Rng) -> Shape {
        match kind {
            TerrainKind::Flat => Shape::Flat,
            TerrainKind::SlopeUp => Shape::Pyramid { slope: 0.4 * d },
            TerrainKind::SlopeDown => Shape::Pyramid { slope: -0.4 * d },
            TerrainKind::StairsUp | TerrainKind::StairsDown => {
                let sign = if kind == TerrainKind::StairsUp {
                    1.0
                } else {
                    -1.0
                };
                Shape::Stairs {
                    step_height: sign * (0.05 + 0.18 * d),
                    step_width: 0.31 * scale,
                }
            }
            TerrainKind::Rough => {
                // Bumps up to 0.1 m on a coarse lattice, interpolated.
                let amplitude = 0.02 + 0.08 * d;
                let cell = 0.2 * scale;
                let n = (2.0 * half / cell).ceil() as usize + 2;
                let values = (0..n * n)
                    .map(|_| rng.random_range(-amplitude..=amplitude))
                    .collect();
                Shape::Rough {
                    amplitude,
                    cell,
                    n,
                    half,
                    values,
                }
            }
            TerrainKind::Obstacles => {
                // legged_gym: 20 blocks of 1–2 m per 8×8 m tile, height 0.05 + 0.2·d.
                let max_h = 0.05 + 0.2 * d;
                let area = (2.0 * half) * (2.0 * half);
                let count = (20.0 * area / 64.0) as usize;
                let mut blocks = Vec::with_capacity(count);
                while blocks.len() < count {
                    let w = rng.random_range(1.0..=2.0) * scale;
                    let l = rng.random_range(1.0..=2.0) * scale;
                    let cx = rng.random_range(-half..=half);
                    let cy = rng.random_range(-half..=half);
                    let h = max_h * [-1.0, -0.5, 0.5, 1.0][rng.random_range(0..4)];
                    let rect = [cx - 0.5 * w, cx + 0.5 * w, cy - 0.5 * l, cy + 0.5 * l];
                    // Keep the spawn platform clear.
                    let overlaps_platform = rect[0] < PLATFORM_HALF
                        && rect[1] > -PLATFORM_HALF
                        && rect[2] < PLATFORM_HALF
                        && rect[3] > -PLATFORM_HALF;
                    if !overlaps_platform {
                        blocks.push((rect, h));
                    }
                }
                Shape::Obstacles { blocks }
            }
            TerrainKind::SteppingStones => Shape::Stones {
                size: (1.5 * (1.05 - d)).max(0.25) * scale,
                gap: 0.05 + 0.25 * d,
            },
        }
    }

    fn height(&self, x: f32, y: f32) -> f32 {
        let r = x.abs().max(y.abs());
        let past_platform = (r - PLATFORM_HALF).max(0.0);
        match self {
            Shape::Flat => 0.0,
            Shape::Pyramid { slope } => slope * past_platform,
            Shape::Stairs {
                step_height,
                step_width,
            } => step_height * (past_platform / step_width).ceil(),
            Shape::Rough {
                cell,
                n,
                half,
                values,
                amplitude,
            } => {
                let fx = (x + half) / cell;
                let fy = (y + half) / cell;
                let (ix, iy) = ((fx as usize).min(n - 2), (fy as usize).min(n - 2));
                let (tx, ty) = (fx - ix as f32, fy - iy as f32);
                let v = |i: usize, j: usize| values[j * n + i];
                let a = v(ix, iy) + (v(ix + 1, iy) - v(ix, iy)) * tx;
                let b = v(ix, iy + 1) + (v(ix + 1, iy + 1) - v(ix, iy + 1)) * tx;
                (a + (b - a) * ty).clamp(-amplitude, *amplitude)
            }
            Shape::Obstacles { blocks } => blocks
                .iter()
                .rev()
                .find(|(b, _)| x >= b[0] && x <= b[1] && y >= b[2] && y <= b[3])
                .map(|(_, h)| *h)
                .unwrap_or(0.0),
            Shape::Stones { size, gap } => {
                if r <= PLATFORM_HALF {
                    return 0.0;
                }
                let period = size + gap;
                let in_gap = |v: f32| (v - PLATFORM_HALF).rem_euclid(period) > *size;
                if in_gap(x.abs()) || in_gap(y.abs()) {
                    -PIT_DEPTH
                } else {
                    0.0
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> MapConfig {
        MapConfig {
            size: 12.0,
            resolution: 0.1,
        }
    }

    #[test]
    fn same_genome_same_heights_other_seed_other_heights() {
        let g = TerrainGenome::new(TerrainKind::Rough, 0.7, 5);
        assert_eq!(generate(&g, &map()), generate(&g, &map()));
        let other = TerrainGenome { seed: 6, ..g };
        assert_ne!(
            generate(&g, &map()).heights(),
            generate(&other, &map()).heights()
        );
    }

    #[test]
    fn difficulty_scales_like_legged_gym() {
        let m = map();
        let stairs = generate(&TerrainGenome::new(TerrainKind::StairsUp, 1.0, 0), &m);
        // First step just outside the platform is 0.05 + 0.18 m high.
        assert!((stairs.height_at(1.1, 0.0) - 0.23).abs() < 1e-5);
        let slope = generate(&TerrainGenome::new(TerrainKind::SlopeDown, 0.5, 0), &m);
        assert!((slope.height_at(3.0, 0.0) - (-0.2 * 2.0)).abs() < 1e-4);
        let rough = generate(&TerrainGenome::new(TerrainKind::Rough, 1.0, 0), &m);
        let (lo, hi) = rough.range();
        assert!(lo >= -0.1 - 1e-6 && hi <= 0.1 + 1e-6 && hi - lo > 0.1);
        for kind in TerrainKind::ALL {
            let h = generate(&TerrainGenome::new(kind, 1.0, 3), &m);
            assert!(h.height_at(0.0, 0.0).abs() <= 0.1, "{kind:?} platform");
        }
    }

    #[test]
    fn collider_matches_the_map_at_grid_points() {
        let g = TerrainGenome::new(TerrainKind::Obstacles, 0.8, 2);
        let h = generate(&g, &map());
        let mut world = PhysicsWorld::new();
        let body = world.insert_body(RigidBodyBuilder::fixed());
        world.insert_collider(h.collider(), Some(body));
        world.step();
        for &(ix, iy) in &[(10usize, 20usize), (60, 60), (100, 33), (5, 110)] {
            let (x, y) = (h.coord(ix), h.coord(iy));
            let ray = Ray::new(Vector::new(x, y, 10.0), Vector::new(0.0, 0.0, -1.0));
            let (_, toi) = world
                .cast_ray(&ray, 100.0, true, QueryFilter::default())
                .expect("ray hits the terrain");
            let hit_z = 10.0 - toi;
            let expected = h.heights()[iy * h.points_per_side() + ix];
            assert!(
                (hit_z - expected).abs() < 1e-3,
                "({x},{y}): {hit_z} vs {expected}"
            );
        }
    }
}
