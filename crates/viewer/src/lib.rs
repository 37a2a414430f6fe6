//! Watching a policy walk: [`record`] runs episodes of one or more policies
//! on one terrain and seed and keeps every frame (each link's pose, the
//! treat and its ring, contacts, reward terms, the curriculum distance),
//! with the terrain's heightfield and the robot's URDF visuals, as an
//! [`EpisodeFile`] (`episode.json`, format `pedigree-episode` v1, the
//! schema in `web/README.md`). [`write_page`] writes it beside `index.html`,
//! a self-contained player (three.js from the npm registry, bundled at
//! build time and inlined): nothing is fetched when the page opens, so it
//! works from a headless training box copied to a laptop.

pub mod mesh;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_learn::checkpoint;
use pedigree_learn::policy::ActorCritic;
use pedigree_learn::EnvSpec;
use pedigree_proto::{EnvConfig, TerrainGenome};
use pedigree_sim::{VecEnv, VisualShape};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use mesh::MeshData;

/// `format` of an episode file.
pub const FORMAT: &str = "pedigree-episode";
/// Its version.
pub const VERSION: u32 = 1;
/// The names of the reward terms, in the file's order.
pub const REWARD_TERMS: [&str; 9] = [
    "fetch",
    "progress",
    "alive",
    "torque",
    "action_rate",
    "orientation",
    "termination",
    "link_contact",
    "feet_air_time",
];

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

/// What acts in an episode.
pub enum Policy {
    /// A trained checkpoint: its mean action, or samples.
    Checkpoint {
        /// The policy.
        policy: Box<ActorCritic>,
        /// Sample actions (seeded) instead of the mean.
        stochastic: bool,
        /// Who it is, for the page.
        label: String,
    },
    /// All-zero actions (the default stance held by the PD controllers).
    Zero,
}

impl Policy {
    /// Loads a checkpoint for envs of `cfg`.
    pub fn load(path: &Path, cfg: &EnvConfig, stochastic: bool) -> Result<Policy> {
        let layout = VecEnv::layout_of(cfg)?;
        let loaded = checkpoint::load(path, &EnvSpec::of_layout(&layout), tch::Device::Cpu)
            .with_context(|| format!("checkpoint {}", path.display()))?;
        let p = &loaded.manifest.provenance;
        let label = format!(
            "{} · iteration {}",
            if p.run.is_empty() {
                path.display().to_string()
            } else {
                p.run.clone()
            },
            p.iteration
        );
        Ok(Policy::Checkpoint {
            policy: Box::new(loaded.policy),
            stochastic,
            label,
        })
    }

    fn label(&self) -> String {
        match self {
            Policy::Checkpoint { label, .. } => label.clone(),
            Policy::Zero => "zero policy (default stance)".into(),
        }
    }

    fn kind(&self) -> &'static str {
        match self {
            Policy::Checkpoint {
                stochastic: true, ..
            } => "sample",
            Policy::Checkpoint { .. } => "mean",
            Policy::Zero => "zero",
        }
    }

    fn act(&self, obs: &[f32], actions: &mut [f32], rng: &mut ChaCha8Rng) {
        match self {
            Policy::Zero => actions.fill(0.0),
            Policy::Checkpoint {
                policy, stochastic, ..
            } => tch::no_grad(|| {
                let raw = tch::Tensor::from_slice(obs).view([1, obs.len() as i64]);
                let dist = policy.label(&raw);
                let act = if *stochastic {
                    use rand_distr::{Distribution, StandardNormal};
                    let noise: Vec<f32> = (0..actions.len())
                        .map(|_| StandardNormal.sample(rng))
                        .collect();
                    &dist.mean
                        + &dist.std
                            * tch::Tensor::from_slice(&noise).view([1, actions.len() as i64])
                } else {
                    dist.mean
                };
                let flat = act.view([-1]);
                let v: Vec<f32> = Vec::<f32>::try_from(&flat).expect("f32 actions");
                actions.copy_from_slice(&v);
            }),
        }
    }
}

/// Rounds to a step so the JSON stays small (0.1 mm, 1e-4 of a quaternion).
fn round(x: f32, step: f32) -> f32 {
    if x.is_finite() {
        (x / step).round() * step
    } else {
        x
    }
}

/// The env config of a recording: `base` on the one terrain (as given, no
/// terrain levels), one env, `seed`.
pub fn env_for(base: &EnvConfig, terrain: TerrainGenome, seed: u64) -> Result<EnvConfig> {
    let mut cfg = base.clone();
    cfg.terrains = vec![terrain];
    cfg.task.terrain_levels = Default::default();
    cfg.num_envs = 1;
    cfg.physics.pups_per_world = 1;
    cfg.seed = seed;
    cfg.validate()
        .map_err(|e| anyhow!("the recording's env: {}: {}", e.field, e.message))?;
    Ok(cfg)
}

/// Runs each policy for `seconds` on `cfg`'s terrain (the same seed for
/// all, so they start alike) and returns the recording.
pub fn record(cfg: &EnvConfig, policies: &[Policy], seconds: f32) -> Result<EpisodeFile> {
    if policies.is_empty() {
        bail!("nothing to record: no policy");
    }
    if !(seconds > 0.0 && seconds.is_finite()) {
        bail!("--seconds must be positive, not {seconds}");
    }
    let dt = cfg.policy_dt();
    let steps = (seconds / dt).round().max(1.0) as usize;
    let mut episodes = Vec::new();
    let mut scene = None;
    for policy in policies {
        let mut env = VecEnv::new(cfg.clone())?;
        if scene.is_none() {
            scene = Some(scene_of(&env, cfg));
        }
        episodes.push(run_episode(&mut env, policy, steps, cfg.seed)?);
    }
    let (terrain, robot) = scene.expect("one policy at least");
    let labels: Vec<String> = episodes.iter().map(|e| e.label.clone()).collect();
    let file = EpisodeFile {
        format: FORMAT.into(),
        version: VERSION,
        title: format!("{} on {}", labels.join(" vs "), terrain.genome),
        dt,
        terrain,
        robot,
        episodes,
    };
    file.validate()?;
    Ok(file)
}

/// Link order of the file: the base first, then the model's order.
fn link_order(env: &VecEnv) -> Vec<usize> {
    let root = env.robot().root_link();
    std::iter::once(root)
        .chain((0..env.robot().links.len()).filter(|&i| i != root))
        .collect()
}

/// Why a primitive cannot be drawn (a size that is not positive), if so.
fn degenerate(shape: &Shape) -> Option<String> {
    let pos = |x: f32| x.is_finite() && x > 0.0;
    match shape {
        Shape::Box { size } if !size.iter().all(|&x| pos(x)) => {
            Some(format!("box of size {size:?} (sizes must be > 0)"))
        }
        Shape::Sphere { radius } if !pos(*radius) => {
            Some(format!("sphere of radius {radius} (must be > 0)"))
        }
        Shape::Cylinder { radius, length } | Shape::Capsule { radius, length }
            if !pos(*radius) || length.is_nan() || *length < 0.0 =>
        {
            Some(format!(
                "radius {radius}, length {length} (radius > 0, length ≥ 0)"
            ))
        }
        _ => None,
    }
}

fn scene_of(env: &VecEnv, cfg: &EnvConfig) -> (TerrainData, RobotData) {
    let e = &env.envs()[0];
    let map = e.map();
    let terrain = TerrainData {
        genome: e.genome().to_string(),
        points_per_side: map.points_per_side(),
        resolution: map.resolution(),
        origin: [map.coord(0), map.coord(0)],
        heights: map.heights().iter().map(|&h| round(h, 1e-3)).collect(),
    };
    let model = env.robot();
    let order = link_order(env);
    let (meshes, slots) = robot_meshes(order.iter().map(|&i| &model.links[i]));
    let links = order
        .into_iter()
        .map(|i| {
            let l = &model.links[i];
            LinkData {
                name: l.name.clone(),
                visuals: l
                    .visuals
                    .iter()
                    .map(|v| {
                        let shape = match &v.shape {
                            VisualShape::Box { size } => Shape::Box { size: *size },
                            VisualShape::Sphere { radius } => Shape::Sphere { radius: *radius },
                            VisualShape::Cylinder { radius, length } => Shape::Cylinder {
                                radius: *radius,
                                length: *length,
                            },
                            VisualShape::Capsule { radius, length } => Shape::Capsule {
                                radius: *radius,
                                length: *length,
                            },
                            VisualShape::Mesh { path, scale, .. } => {
                                match &slots[&mesh_key(path, *scale)] {
                                    Ok(mesh) => Shape::Mesh { mesh: *mesh },
                                    Err(why) => Shape::Marker { why: why.clone() },
                                }
                            }
                        };
                        let shape = match degenerate(&shape) {
                            Some(why) => Shape::Marker { why },
                            None => shape,
                        };
                        if let Shape::Marker { why } = &shape {
                            eprintln!("record: link {}: {why}; drawn as a marker", l.name);
                        }
                        VisualData {
                            shape,
                            xyz: v.xyz,
                            quat: v.quat,
                            rgba: v.rgba,
                        }
                    })
                    .collect(),
            }
        })
        .collect();
    let name = cfg
        .robot
        .urdf
        .as_ref()
        .and_then(|p| p.file_stem())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "pup".into());
    (
        terrain,
        RobotData {
            name,
            links,
            meshes,
        },
    )
}

/// A mesh file at one scale (the same file at two scales is two meshes).
type MeshKey = (PathBuf, [u32; 3]);

fn mesh_key(path: &Path, scale: [f32; 3]) -> MeshKey {
    (path.to_path_buf(), scale.map(f32::to_bits))
}

/// Every mesh file the links' visuals name, loaded once and fitted into
/// [`mesh::TRIANGLE_BUDGET`] together; for each, its index in the list or
/// why it cannot be drawn.
fn robot_meshes<'a>(
    links: impl Iterator<Item = &'a pedigree_sim::LinkVisuals>,
) -> (Vec<MeshData>, BTreeMap<MeshKey, Result<usize, String>>) {
    let mut sources: Vec<(MeshKey, String, [f32; 3])> = Vec::new();
    for l in links {
        for v in &l.visuals {
            if let VisualShape::Mesh {
                filename,
                path,
                scale,
            } = &v.shape
            {
                let key = mesh_key(path, *scale);
                if !sources.iter().any(|(k, _, _)| *k == key) {
                    sources.push((key, filename.clone(), *scale));
                }
            }
        }
    }
    let loaded: Vec<Result<mesh::Loaded, String>> = sources
        .iter()
        .map(|((path, _), _, scale)| mesh::load(path, *scale))
        .collect();
    let sizes: Vec<usize> = loaded
        .iter()
        .filter_map(|m| m.as_ref().ok().map(mesh::Loaded::triangles))
        .collect();
    let mut targets = mesh::targets(&sizes, mesh::TRIANGLE_BUDGET).into_iter();
    let mut meshes = Vec::new();
    let mut slots = BTreeMap::new();
    for ((key, file, scale), m) in sources.into_iter().zip(loaded) {
        let slot = m.map(|m| {
            let (positions, indices) = mesh::fit(&m, targets.next().expect("one per mesh"));
            meshes.push(MeshData {
                file,
                scale,
                source_triangles: m.triangles(),
                positions,
                indices,
            });
            meshes.len() - 1
        });
        slots.insert(key, slot);
    }
    if !meshes.is_empty() {
        let source: usize = meshes.iter().map(|m| m.source_triangles).sum();
        let drawn: usize = meshes.iter().map(MeshData::triangles).sum();
        eprintln!(
            "record: {} mesh file(s), {source} triangles, drawn with {drawn} (the page's budget is {})",
            meshes.len(),
            mesh::TRIANGLE_BUDGET
        );
    }
    (meshes, slots)
}

fn run_episode(env: &mut VecEnv, policy: &Policy, steps: usize, seed: u64) -> Result<EpisodeData> {
    let order = link_order(env);
    let mut inverse = vec![0u32; order.len()];
    for (k, &i) in order.iter().enumerate() {
        inverse[i] = k as u32;
    }
    let (d, a) = (env.obs_dim(), env.action_dim());
    let mut obs = vec![0.0f32; d];
    env.observe(&mut obs)?;
    let mut actions = vec![0.0f32; a];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = EpisodeData {
        label: policy.label(),
        policy: policy.kind().into(),
        seed,
        frames: 0,
        poses: Vec::new(),
        treat: Vec::new(),
        ring_center: Vec::new(),
        d: Vec::new(),
        contacts: Vec::new(),
        reward_terms: REWARD_TERMS.iter().map(|s| s.to_string()).collect(),
        rewards: Vec::new(),
        resets: vec![0],
        fetches: Vec::new(),
        nan_resets: Vec::new(),
    };
    let mut ring = [0.0f32; 2];
    let mut last_treat = [f32::NAN; 2];
    for frame in 0..=steps {
        let mut terms = [0.0f32; REWARD_TERMS.len()];
        if frame > 0 {
            policy.act(&obs, &mut actions, &mut rng);
            let info = env.env_mut(0).step(&actions, &mut obs);
            let t = info.terms;
            terms = [
                t.fetch,
                t.progress,
                t.alive,
                t.torque,
                t.action_rate,
                t.orientation,
                t.termination,
                t.link_contact,
                t.feet_air_time,
            ];
            if info.done || info.truncated {
                out.resets.push(frame);
            }
            if info.fetched {
                out.fetches.push(frame);
            }
            if info.nan_reset {
                out.nan_resets.push(frame);
            }
        }
        let e = &env.envs()[0];
        let poses = e.link_poses(env.world_of(0));
        for &i in &order {
            let p = poses[i];
            out.poses.extend(
                p[..3]
                    .iter()
                    .map(|&x| round(x, 1e-4))
                    .chain(p[3..].iter().map(|&x| round(x, 1e-4))),
            );
        }
        let treat = e.treat();
        // A new treat is placed `d` from where the base is right then.
        if treat != last_treat {
            let b = e.base_position();
            ring = [b[0], b[1]];
            last_treat = treat;
        }
        out.treat.extend(treat.iter().map(|&x| round(x, 1e-4)));
        out.ring_center.extend(ring.iter().map(|&x| round(x, 1e-4)));
        out.d.push(round(e.curriculum().distance(), 1e-4));
        let mut c: Vec<u32> = e
            .link_contacts(env.world_of(0))
            .iter()
            .map(|&i| inverse[i])
            .collect();
        c.sort_unstable();
        out.contacts.push(c);
        out.rewards.extend(terms.iter().map(|&x| round(x, 1e-6)));
        out.frames += 1;
    }
    Ok(out)
}

/// The page template (from web/src) and the bundled player (build.rs).
const TEMPLATE: &str = include_str!("../web/src/template.html");
const VIEWER_JS: &str = include_str!(concat!(env!("OUT_DIR"), "/viewer.js"));
const JS_SLOT: &str = "__PEDIGREE_VIEWER_JS__";
const JSON_SLOT: &str = "__PEDIGREE_EPISODE_JSON__";

/// `index.html` for a recording: the template with the player and the
/// episode inlined. Every `<` of the JSON becomes `\u003c` (it occurs only
/// inside strings, where the escape means the same), so no label can end
/// or open the script element it sits in.
pub fn page_html(file: &EpisodeFile) -> Result<String> {
    let json = serde_json::to_string(file)?.replace('<', "\\u003c");
    let mut slots = Vec::new();
    for (slot, text) in [(JS_SLOT, VIEWER_JS), (JSON_SLOT, json.as_str())] {
        let at: Vec<usize> = TEMPLATE.match_indices(slot).map(|m| m.0).collect();
        if at.len() != 1 {
            bail!(
                "the page template holds {slot} {} times, not once",
                at.len()
            );
        }
        slots.push((at[0], slot.len(), text));
    }
    slots.sort_by_key(|s| s.0);
    // One pass over the template: nothing inserted is searched again.
    let mut html = String::with_capacity(TEMPLATE.len() + VIEWER_JS.len() + json.len());
    let mut from = 0;
    for (at, len, text) in slots {
        html.push_str(&TEMPLATE[from..at]);
        html.push_str(text);
        from = at + len;
    }
    html.push_str(&TEMPLATE[from..]);
    Ok(html)
}

/// Writes `dir/episode.json` and `dir/index.html`; returns the page's path.
pub fn write_page(dir: &Path, file: &EpisodeFile) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let json = dir.join("episode.json");
    checkpoint::write_atomic(&json, serde_json::to_string(file)?.as_bytes())?;
    let page = dir.join("index.html");
    checkpoint::write_atomic(&page, page_html(file)?.as_bytes())?;
    Ok(page)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> EnvConfig {
        let mut c = EnvConfig::default();
        c.task.episode_s = 1.0;
        env_for(&c, "rough:0.5".parse().unwrap(), 5).unwrap()
    }

    #[test]
    fn the_json_round_trips_and_matches_the_simulators_own_poses() {
        let cfg = cfg();
        let file = record(&cfg, &[Policy::Zero], 1.5).unwrap();
        let text = serde_json::to_string(&file).unwrap();
        let back: EpisodeFile = serde_json::from_str(&text).unwrap();
        assert_eq!(back, file);
        back.validate().unwrap();
        let ep = &back.episodes[0];
        assert_eq!(ep.frames, (1.5 / cfg.policy_dt()).round() as usize + 1);
        // A 1 s episode ends at least once within 1.5 s.
        assert!(ep.resets.len() >= 2, "{:?}", ep.resets);
        // The simulator, stepped alike, is where the file says it is.
        let mut env = VecEnv::new(cfg.clone()).unwrap();
        let order = link_order(&env);
        assert_eq!(
            back.robot.links[0].name,
            env.robot().links[env.robot().root_link()].name
        );
        let mut obs = vec![0.0; env.obs_dim()];
        let zero = vec![0.0; env.action_dim()];
        let links = back.robot.links.len();
        for frame in 0..ep.frames {
            if frame > 0 {
                env.env_mut(0).step(&zero, &mut obs);
            }
            let poses = env.envs()[0].link_poses(env.world_of(0));
            for (k, &i) in order.iter().enumerate() {
                let got = ep.pose(frame, links, k);
                for (a, b) in got.iter().zip(&poses[i]) {
                    assert!(
                        (a - b).abs() <= 1e-4,
                        "frame {frame} link {k}: {got:?} vs {:?}",
                        poses[i]
                    );
                }
            }
            let t = env.envs()[0].treat();
            assert!((ep.treat[2 * frame] - t[0]).abs() <= 1e-4);
            assert!((ep.d[frame] - env.envs()[0].curriculum().distance()).abs() <= 1e-4);
        }
        // The standing pup touches the ground with its feet.
        assert!(ep.contacts.iter().any(|c| !c.is_empty()));
        // Visuals came from the URDF: the base is a box.
        assert!(matches!(
            back.robot.links[0].visuals[0].shape,
            Shape::Box { .. }
        ));
    }

    #[test]
    fn twenty_seconds_stay_under_a_few_megabytes() {
        let mut base = EnvConfig::default();
        base.task.episode_s = 20.0;
        let cfg = env_for(&base, "rough:0.5".parse().unwrap(), 1).unwrap();
        let file = record(&cfg, &[Policy::Zero], 20.0).unwrap();
        let json = serde_json::to_string(&file).unwrap().len();
        let html = page_html(&file).unwrap().len();
        eprintln!("20 s recording: episode.json {json} bytes, index.html {html} bytes");
        assert!(json < 3 << 20, "{json}");
        assert!(html < 4 << 20, "{html}");
    }

    #[test]
    fn the_page_inlines_the_player_and_escapes_the_json() {
        let mut file = record(&cfg(), &[Policy::Zero], 0.2).unwrap();
        file.title = "</script><!--<script>".into();
        let html = page_html(&file).unwrap();
        assert!(!html.contains(JS_SLOT) && !html.contains(JSON_SLOT));
        assert!(!html.contains("</script><!--"));
        assert!(html.contains("\\u003c/script>\\u003c!--"));
        // Nothing to fetch: no http(s) URL outside the inlined code's strings
        // is needed, and the player is inside.
        assert!(html.contains(VIEWER_JS));
        let bad = "episode.json v0";
        let mut broken = file.clone();
        broken.episodes[0].d.pop();
        let e = broken.validate().unwrap_err().to_string();
        assert!(e.contains("episodes[0].d"), "{e} ({bad})");
    }
}
