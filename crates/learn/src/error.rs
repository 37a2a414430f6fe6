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
    /// The envs did something the learner cannot use. Its words come
    /// from the env behind [`crate::runner::VecEnvironment`] (the sim in
    /// process, or the sim actors over shared memory), which owns its own
    /// error types.
    #[error("env: {0}")]
    Env(String),
    /// The policy or a parent does not fit the envs' observation and
    /// action sizes.
    #[error("{0}")]
    Shape(String),
    /// The job file (or a field of it) is not usable.
    #[error(transparent)]
    Config(#[from] pedigree_proto::ConfigError),
    /// The job config would not serialise into the run folder.
    #[error("job config does not serialise: {0}")]
    ConfigSerialise(#[from] toml::ser::Error),
    /// What a run starts from (`init_from`, `--resume`) cannot be used.
    #[error("{from}: {message}")]
    StartFrom {
        /// `init_from <path>` or `--resume <path>`.
        from: String,
        /// Why.
        message: String,
    },
    /// A new run's folder already holds checkpoints.
    #[error("{} already holds checkpoints: pass --resume to continue that run, or give the job another `name`", dir.display())]
    RunExists {
        /// The run folder.
        dir: PathBuf,
    },
    /// The runner's own state in a checkpoint does not read back.
    #[error("checkpoint {0}")]
    TrainState(String),
    /// The optimiser state in a checkpoint is missing a tensor or has the
    /// wrong shape.
    #[error("{0}")]
    OptimiserState(String),
    /// A training log (`metrics.csv`) that does not read back.
    #[error("{origin}: {message}")]
    Log {
        /// The log (its path, or what it was read from).
        origin: String,
        /// What is wrong, with the row and column.
        message: String,
    },
    /// Another live process already writes the folder.
    #[error("{} already has a live {role} ({holder}, holding {}): stop it first; only one {role} may write there", dir.display(), lock.display())]
    Locked {
        /// The folder.
        dir: PathBuf,
        /// The role that holds it (`learner`, `manager`, …).
        role: String,
        /// Who holds it, as its lock file says.
        holder: String,
        /// The lock file.
        lock: PathBuf,
    },
    /// The stop signals could not be hooked.
    #[error("signal handler: {0}")]
    Signal(std::io::Error),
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
