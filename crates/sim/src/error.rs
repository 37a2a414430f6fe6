//! The one error type of the simulator.

use std::path::PathBuf;

/// What can go wrong when building worlds.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The URDF could not be read or parsed.
    #[error("robot URDF {file}: {message}")]
    Urdf {
        /// The URDF file (`<embedded pup>` for the shipped one).
        file: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The URDF and the robot config do not make a robot: every problem,
    /// each naming its joint and, where one fixes it, its config field.
    #[error("robot {}: {}", file.display(), problems.join("; "))]
    Robot {
        /// The URDF.
        file: std::path::PathBuf,
        /// What is wrong, one entry per field.
        problems: Vec<String>,
    },
    /// The config failed validation.
    #[error(transparent)]
    Config(#[from] pedigree_proto::ConfigError),
    /// A caller passed buffers of the wrong size.
    #[error("buffer `{name}` has {got} values, expected {expected}")]
    Buffer {
        /// Which buffer.
        name: &'static str,
        /// Its length.
        got: usize,
        /// The length required.
        expected: usize,
    },
    /// A scoring protocol was asked for something it cannot do.
    #[error("scoring: {0}")]
    Scoring(String),
    /// A saved sim state was refused (see [`crate::saved`]).
    #[error("sim state: {0}")]
    SavedState(String),
    /// Writing a picture failed.
    #[error("writing {file}: {message}")]
    Image {
        /// The output file.
        file: PathBuf,
        /// What failed.
        message: String,
    },
}
