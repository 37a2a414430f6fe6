//! Recording episodes: the policies that act, the env they act in, and
//! every frame kept.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_learn::actor::PolicyActor;
use pedigree_learn::checkpoint;
use pedigree_learn::policy::ActorCritic;
use pedigree_learn::EnvSpec;
use pedigree_proto::{EnvConfig, RewardTerm, TerrainGenome};
use pedigree_sim::{VecEnv, VisualShape};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::format::*;
use crate::mesh::{self, MeshData};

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

    /// The actor of one episode seeded with `seed` (`None`: all zeros).
    fn actor(&self, seed: u64) -> Option<PolicyActor<'_>> {
        match self {
            Policy::Zero => None,
            Policy::Checkpoint {
                policy,
                stochastic: true,
                ..
            } => Some(PolicyActor::sampled(
                policy,
                ChaCha8Rng::seed_from_u64(seed),
            )),
            Policy::Checkpoint { policy, .. } => Some(PolicyActor::mean(policy)),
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
pub(crate) fn link_order(env: &VecEnv) -> Vec<usize> {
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
    let mut actor = policy.actor(seed);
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
        reward_terms: RewardTerm::ALL
            .iter()
            .map(|t| t.name().to_string())
            .collect(),
        rewards: Vec::new(),
        resets: vec![0],
        fetches: Vec::new(),
        nan_resets: Vec::new(),
    };
    let mut ring = [0.0f32; 2];
    let mut last_treat = [f32::NAN; 2];
    for frame in 0..=steps {
        let mut terms = [0.0f32; RewardTerm::ALL.len()];
        if frame > 0 {
            match actor.as_mut() {
                Some(actor) => actor.act(&obs, &mut actions),
                None => actions.fill(0.0),
            }
            let info = env.env_mut(0).step(&actions, &mut obs);
            terms = info.terms.values();
            if info.end.is_some() {
                out.resets.push(frame);
            }
            if info.fetched {
                out.fetches.push(frame);
            }
            if info.nan_reset() {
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
