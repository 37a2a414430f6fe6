//! The one error type of this crate.

use std::path::PathBuf;

/// What can go wrong while learning, checkpointing or logging.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// libtorch refused an operation.
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file at fault.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A checkpoint is unreadable, truncated or inconsistent.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// The manifest or weights file at fault.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A checkpoint was made for another env or architecture.
    #[error("checkpoint {path}: `{field}` is {found} but {expected} is required")]
    Mismatch {
        /// The manifest.
        path: PathBuf,
        /// The manifest field that differs.
        field: String,
        /// What this job needs.
        expected: String,
        /// What the checkpoint has.
        found: String,
    },
    /// The envs did something the learner cannot use.
    #[error("env: {0}")]
    Env(String),
    /// A shape or argument does not fit.
    #[error("{0}")]
    Invalid(String),
}

impl LearnError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> LearnError {
        LearnError::Io {
            path: path.into(),
            source,
        }
    }
}
