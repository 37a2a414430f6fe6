//! The parents of a job (`[[experts]]`) and where a checkpoint is.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{ConfigError, FieldError};

/// Where a checkpoint is. In a job file it is a path (a manifest such as
/// `…/ckpt_000100.json`, or its folder's `latest.json`); in the job an
/// evolution's manager hands a worker it is a blob of the run's store,
/// `{ blob = "<sha256>" }`, which the worker fetches, unpacks and replaces
/// by the path before it launches the job.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CheckpointRef {
    /// A manifest (or a checkpoints folder's `latest.json`) on this host.
    Path(PathBuf),
    /// A checkpoint bundle in the run's blob store.
    Blob {
        /// Its sha256, hex.
        blob: String,
    },
}

impl CheckpointRef {
    /// The manifest to load; a blob is an error naming `field` (only a
    /// worker resolves blobs).
    pub fn local(&self, field: &str) -> Result<&Path, FieldError> {
        match self {
            CheckpointRef::Path(p) => Ok(p),
            CheckpointRef::Blob { blob } => Err(FieldError {
                field: field.to_string(),
                message: format!(
                    "names blob {blob} of a run's store; only `pedigree worker` resolves blobs (give a manifest path)"
                ),
            }),
        }
    }
}

impl From<PathBuf> for CheckpointRef {
    fn from(p: PathBuf) -> CheckpointRef {
        CheckpointRef::Path(p)
    }
}

impl std::fmt::Display for CheckpointRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CheckpointRef::Path(p) => write!(f, "{}", p.display()),
            CheckpointRef::Blob { blob } => write!(f, "blob {blob}"),
        }
    }
}

/// One parent: a checkpoint and the terrains (indices into `env.terrains`)
/// whose envs it labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpertConfig {
    /// Its checkpoint.
    pub checkpoint: CheckpointRef,
    /// Indices into `env.terrains` routed to this parent.
    pub terrains: Vec<usize>,
}

impl ExpertConfig {
    /// The manifest of this parent, expert `index` of the job in `file`; a
    /// blob is an error naming the field.
    pub fn manifest(&self, index: usize, file: &Path) -> Result<&Path, ConfigError> {
        let field = format!("experts[{index}].checkpoint");
        self.checkpoint.local(&field).map_err(|e| e.in_file(file))
    }
}
