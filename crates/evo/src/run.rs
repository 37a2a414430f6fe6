//! What a run is, as the manager opens it: the evolution's config, the
//! policy that picks its jobs, and what it starts from. The command line
//! builds one ([`RunDefinition::evolution`] or
//! [`crate::sweep::SweepConfig::definition`]); nothing below it asks
//! again which kind of run it is.

use std::path::PathBuf;

use pedigree_proto::TerrainGenome;

use crate::config::EvolveConfig;
use crate::selection::{DefaultPolicy, SelectionPolicy};

/// A run of the manager.
pub struct RunDefinition {
    /// The evolution config (a sweep's is derived from its own).
    pub config: EvolveConfig,
    /// Chooses the jobs.
    pub policy: Box<dyn SelectionPolicy + Send>,
    /// Config text beyond [`RunDefinition::config`] that a resumed run must
    /// match (a sweep's whole config).
    pub extra_config: Option<String>,
    /// Species trained elsewhere, added at the first start.
    pub imports: Vec<Import>,
}

impl RunDefinition {
    /// PG-1's evolution of `config`: the default policy, nothing imported.
    pub fn evolution(config: EvolveConfig) -> RunDefinition {
        RunDefinition {
            config,
            policy: Box::new(DefaultPolicy),
            extra_config: None,
            imports: Vec::new(),
        }
    }
}

/// A species to add from a checkpoint.
#[derive(Debug, Clone)]
pub struct Import {
    /// Its job's name.
    pub name: String,
    /// The checkpoint manifest.
    pub checkpoint: PathBuf,
    /// The terrains it is a specialist of (in the pool).
    pub niche: Vec<TerrainGenome>,
}
