//! A [`VecEnv`]'s whole state as bytes, for checkpoints that leave the
//! episodes in progress alone: every rapier world (bodies, joints,
//! colliders, contacts with their warm-start impulses, islands, broad
//! phase; rapier's `serde-serialize`) and every pup's own state (episode
//! clock, treat, curriculum, terrain level, last action, random stream).
//! Restored into envs made from the same config, the envs go on exactly as
//! the saved ones would have.
//!
//! The bytes are a [`SavedHeader`] then the body, both bincode. The header
//! is read first, so a state of another format, layout, robot or config is
//! refused with its reason before the body is decoded.

use rapier3d::prelude::PhysicsWorld;
use serde::{Deserialize, Serialize};

use crate::env::saved::PupSaved;
use crate::error::SimError;
use crate::vec_env::VecEnv;
use pedigree_proto::obs::fnv1a64;

/// Bumped whenever the saved body changes meaning, rapier's own
/// serialisation included (a new rapier version bumps it).
pub const SIM_STATE_FORMAT: u32 = 1;
/// The first field of every saved state.
const MAGIC: &str = "pedigree-sim-state";

/// What a saved state says about the envs it came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedHeader {
    magic: String,
    /// [`SIM_STATE_FORMAT`] at writing.
    pub format: u32,
    /// `pedigree-sim`'s version at writing.
    pub sim_version: String,
    /// The observation layout's hash.
    pub layout_hash: u64,
    /// The robot's URDF (its config's path, or the embedded pup) and the
    /// hash of its text.
    pub robot: String,
    /// FNV-1a of the URDF text.
    pub urdf_hash: u64,
    /// Envs saved.
    pub num_envs: u64,
    /// Pups per world.
    pub pups_per_world: u64,
    /// Each config section that shapes the envs, by name, and its hash.
    pub sections: Vec<(String, u64)>,
}

/// The body after the header.
#[derive(Deserialize)]
struct SavedBody {
    worlds: Vec<PhysicsWorld>,
    pups: Vec<PupSaved>,
}

/// [`SavedBody`] as written, borrowing the worlds.
#[derive(Serialize)]
struct SavedBodyRef<'a> {
    worlds: &'a [PhysicsWorld],
    pups: Vec<PupSaved>,
}

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard()
}

fn refused(reason: String) -> SimError {
    SimError::SavedState(reason)
}

impl VecEnv {
    fn saved_header(&self) -> SavedHeader {
        let cfg = self.config();
        let json =
            |v: serde_json::Result<String>| fnv1a64(v.expect("config serialises").as_bytes());
        SavedHeader {
            magic: MAGIC.into(),
            format: SIM_STATE_FORMAT,
            sim_version: env!("CARGO_PKG_VERSION").into(),
            layout_hash: self.layout().hash(),
            robot: match &cfg.robot.urdf {
                Some(p) => p.display().to_string(),
                None => "<embedded pup>".into(),
            },
            urdf_hash: self.robot().urdf_hash,
            num_envs: self.num_envs() as u64,
            pups_per_world: self.pups_per_world() as u64,
            sections: vec![
                ("seed".into(), cfg.seed),
                (
                    "terrains".into(),
                    json(serde_json::to_string(&cfg.terrains)),
                ),
                ("physics".into(), json(serde_json::to_string(&cfg.physics))),
                ("robot".into(), json(serde_json::to_string(&cfg.robot))),
                ("task".into(), json(serde_json::to_string(&cfg.task))),
                ("obs".into(), json(serde_json::to_string(&cfg.obs))),
                ("map".into(), json(serde_json::to_string(&cfg.map))),
            ],
        }
    }

    /// The envs' whole state (see the module docs).
    pub fn save_state(&self) -> Vec<u8> {
        let config = bincode_config();
        let mut bytes = bincode::serde::encode_to_vec(self.saved_header(), config)
            .expect("a sim state header encodes");
        let body = SavedBodyRef {
            worlds: &self.worlds,
            pups: self.envs.iter().map(|e| e.saved()).collect(),
        };
        bytes.extend(bincode::serde::encode_to_vec(&body, config).expect("a sim state encodes"));
        bytes
    }

    /// Reads the header of a saved state, refusing what is not one.
    pub fn saved_header_of(bytes: &[u8]) -> Result<SavedHeader, SimError> {
        let (header, _) = Self::split_saved(bytes)?;
        Ok(header)
    }

    fn split_saved(bytes: &[u8]) -> Result<(SavedHeader, &[u8]), SimError> {
        let not_one = || refused("not a pedigree sim state (no header)".into());
        let (header, used): (SavedHeader, usize) =
            bincode::serde::decode_from_slice(bytes, bincode_config()).map_err(|_| not_one())?;
        if header.magic != MAGIC {
            return Err(not_one());
        }
        Ok((header, &bytes[used..]))
    }

    /// Restores [`VecEnv::save_state`] into these envs, which must be made
    /// from the same config: a state of another format, layout, robot,
    /// env count, packing or config section is refused with its reason,
    /// and the envs are left as they were.
    pub fn load_state(&mut self, bytes: &[u8]) -> Result<(), SimError> {
        let (saved, body) = Self::split_saved(bytes)?;
        let here = self.saved_header();
        if saved.format != here.format {
            return Err(refused(format!(
                "format {} (pedigree-sim {}), this build reads format {}",
                saved.format, saved.sim_version, here.format
            )));
        }
        if saved.layout_hash != here.layout_hash {
            return Err(refused(format!(
                "observation layout {:016x}, these envs' is {:016x}",
                saved.layout_hash, here.layout_hash
            )));
        }
        if saved.urdf_hash != here.urdf_hash {
            return Err(refused(format!(
                "another robot: {} (URDF {:016x}), these envs have {} (URDF {:016x})",
                saved.robot, saved.urdf_hash, here.robot, here.urdf_hash
            )));
        }
        if (saved.num_envs, saved.pups_per_world) != (here.num_envs, here.pups_per_world) {
            return Err(refused(format!(
                "another layout: {} envs in worlds of {}, these are {} in worlds of {}",
                saved.num_envs, saved.pups_per_world, here.num_envs, here.pups_per_world
            )));
        }
        for ((name, a), (_, b)) in saved.sections.iter().zip(&here.sections) {
            if a != b {
                return Err(refused(format!(
                    "the env config's `{name}` differs from the one it was saved under"
                )));
            }
        }
        if saved.sections.len() != here.sections.len() {
            return Err(refused("another set of config sections".into()));
        }
        let (body, _): (SavedBody, usize) =
            bincode::serde::decode_from_slice(body, bincode_config())
                .map_err(|e| refused(format!("the body does not decode: {e}")))?;
        if body.worlds.len() != self.worlds.len() || body.pups.len() != self.envs.len() {
            return Err(refused(format!(
                "{} worlds and {} pups saved, these envs have {} and {}",
                body.worlds.len(),
                body.pups.len(),
                self.worlds.len(),
                self.envs.len()
            )));
        }
        // Every pup is checked before any is touched, so a refusal leaves
        // the envs whole.
        for (i, (env, pup)) in self.envs.iter().zip(&body.pups).enumerate() {
            env.check_saved(pup)
                .map_err(|why| refused(format!("env {i}: {why}")))?;
        }
        self.worlds = body.worlds;
        let per_world = self.pups_per_world();
        for (i, (env, pup)) in self.envs.iter_mut().zip(body.pups).enumerate() {
            env.load_saved(pup, &self.worlds[i / per_world]);
        }
        Ok(())
    }
}
