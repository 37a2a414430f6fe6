//! Why a message from another process was refused.

use super::IPC_LAYOUT_VERSION;

/// A message another process wrote that cannot be used: what was wrong
/// with it, in words that name the message and the figures at fault.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IpcError {
    /// Written by a build of another layout version.
    #[error("{what}: IPC layout version {got}, this build speaks {IPC_LAYOUT_VERSION}")]
    Version {
        /// The message (`obs batch`, `action message`, `label message`).
        what: &'static str,
        /// The version it carries.
        got: u32,
    },
    /// A kind this build does not know.
    #[error("unknown {what} kind {kind}")]
    UnknownKind {
        /// The message family (`batch`, `action`).
        what: &'static str,
        /// The kind it carries.
        kind: u32,
    },
    /// Its sizes disagree with the job's layout or with its own payload.
    #[error("{0}")]
    Size(String),
    /// A value in it the receiver cannot use (non-finite, out of range).
    #[error("{0}")]
    Value(String),
}
