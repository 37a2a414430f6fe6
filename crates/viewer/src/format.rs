//! The episode file (`episode.json`, format `pedigree-episode` v1): a
//! terrain, a robot and episodes of frames, and the checks a reader runs.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::mesh::MeshData;

/// `format` of an episode file.
pub const FORMAT: &str = "pedigree-episode";
/// Its version.
pub const VERSION: u32 = 1;
/// A recording: one terrain, one robot, one or more episodes of equal length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Page title.
    pub title: String,
    /// Seconds between frames (the policy step).
    pub dt: f32,
    /// The heightfield.
    pub terrain: TerrainData,
    /// The robot's links and visuals.
    pub robot: RobotData,
    /// The episodes, side by side in the page.
    pub episodes: Vec<EpisodeData>,
}

/// A heightfield: `heights[iy·n + ix]` at `origin + (ix, iy)·resolution`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TerrainData {
    /// The genome, as `kind:difficulty:seed`.
    pub genome: String,
    /// `n`.
    pub points_per_side: usize,
    /// Metres between points.
    pub resolution: f32,
    /// World x, y of `heights[0]`.
    pub origin: [f32; 2],
    /// `n × n` heights, m.
    pub heights: Vec<f32>,
}

/// The robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotData {
    /// Its name.
    pub name: String,
    /// Links, the base first.
    pub links: Vec<LinkData>,
    /// The mesh files the visuals draw, each once (absent in files written
    /// before meshes were drawn).
    #[serde(default)]
    pub meshes: Vec<MeshData>,
}

/// A link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkData {
    /// URDF name.
    pub name: String,
    /// What is drawn of the link, in the link's frame.
    pub visuals: Vec<VisualData>,
}

/// A visual's geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub enum Shape {
    /// Full extents.
    Box {
        /// x, y, z, m.
        size: [f32; 3],
    },
    /// A sphere.
    Sphere {
        /// Radius, m.
        radius: f32,
    },
    /// Along local z.
    Cylinder {
        /// Radius, m.
        radius: f32,
        /// Length, m.
        length: f32,
    },
    /// Along local z; `length` between the caps' centres.
    Capsule {
        /// Radius, m.
        radius: f32,
        /// Length, m.
        length: f32,
    },
    /// A mesh: `robot.meshes[mesh]`, in the visual's frame.
    Mesh {
        /// Index into [`RobotData::meshes`].
        mesh: usize,
    },
    /// A shape the page cannot draw (an unreadable mesh, a degenerate
    /// primitive): a small marker at its origin, and `why` in the page's
    /// warnings.
    Marker {
        /// What it stands for and why it is not drawn.
        why: String,
    },
}

/// A visual: geometry, origin in the link frame, optional colour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VisualData {
    /// Its shape and size (a box, sphere, capsule, cylinder or mesh).
    #[serde(flatten)]
    pub shape: Shape,
    /// Origin position.
    pub xyz: [f32; 3],
    /// Origin rotation, x, y, z, w.
    pub quat: [f32; 4],
    /// RGBA in 0..1 (none: the viewer's colours).
    pub rgba: Option<[f32; 4]>,
}

/// One episode's frames; arrays are flat, frame-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeData {
    /// Who is walking.
    pub label: String,
    /// `mean`, `sample` or `zero`.
    pub policy: String,
    /// Env seed.
    pub seed: u64,
    /// Frame count `N`.
    pub frames: usize,
    /// `N × L × 7`: per link x, y, z, qx, qy, qz, qw (world, z up).
    pub poses: Vec<f32>,
    /// `N × 2`: treat x, y.
    pub treat: Vec<f32>,
    /// `N × 2`: centre of the treat's ring (the base when it was placed).
    pub ring_center: Vec<f32>,
    /// `N`: curriculum distance (the ring's radius), m.
    pub d: Vec<f32>,
    /// Per frame: links touching the terrain.
    pub contacts: Vec<Vec<u32>>,
    /// Names of the reward terms.
    pub reward_terms: Vec<String>,
    /// `N × K`: the step's weighted reward terms.
    pub rewards: Vec<f32>,
    /// Frames at which a new episode starts (after a fall or time-out).
    pub resets: Vec<usize>,
    /// Frames at which a treat was fetched.
    pub fetches: Vec<usize>,
    /// Frames at which the state went non-finite and the env was reset
    /// (also in `resets`); absent in files written before it was kept.
    #[serde(default)]
    pub nan_resets: Vec<usize>,
}

impl EpisodeData {
    /// Link `link`'s pose at `frame`.
    pub fn pose(&self, frame: usize, links: usize, link: usize) -> [f32; 7] {
        let i = (frame * links + link) * 7;
        self.poses[i..i + 7].try_into().expect("7 values")
    }
}

impl EpisodeFile {
    /// Checks the format, version and every array's length; errors name
    /// the episode and field.
    pub fn validate(&self) -> Result<()> {
        if self.format != FORMAT || self.version != VERSION {
            bail!(
                "format {} v{} is not {FORMAT} v{VERSION}",
                self.format,
                self.version
            );
        }
        let t = &self.terrain;
        if t.heights.len() != t.points_per_side * t.points_per_side {
            bail!(
                "terrain.heights: {} values for {} points per side",
                t.heights.len(),
                t.points_per_side
            );
        }
        for (i, m) in self.robot.meshes.iter().enumerate() {
            if let Some(why) = m.problem() {
                bail!("robot.meshes[{i}] ({}): {why}", m.file);
            }
        }
        for l in &self.robot.links {
            for v in &l.visuals {
                if let Shape::Mesh { mesh } = v.shape {
                    if mesh >= self.robot.meshes.len() {
                        bail!(
                            "robot link {}: mesh {mesh} of {} in robot.meshes",
                            l.name,
                            self.robot.meshes.len()
                        );
                    }
                }
            }
        }
        let links = self.robot.links.len();
        let frames = self.episodes.first().map(|e| e.frames).unwrap_or(0);
        for (i, e) in self.episodes.iter().enumerate() {
            let k = e.reward_terms.len();
            for (field, got, want) in [
                ("frames", e.frames, frames),
                ("poses", e.poses.len(), e.frames * links * 7),
                ("treat", e.treat.len(), e.frames * 2),
                ("ring_center", e.ring_center.len(), e.frames * 2),
                ("d", e.d.len(), e.frames),
                ("contacts", e.contacts.len(), e.frames),
                ("rewards", e.rewards.len(), e.frames * k),
            ] {
                if got != want {
                    bail!("episodes[{i}].{field}: {got} values, expected {want}");
                }
            }
        }
        Ok(())
    }

    /// Reads and checks an `episode.json`.
    pub fn read(path: &Path) -> Result<EpisodeFile> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let f: EpisodeFile =
            serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
        f.validate()
            .with_context(|| format!("{}", path.display()))?;
        Ok(f)
    }
}
