//! The zenoh side shared by the manager and the workers: the session
//! config (peer mode, multicast scouting off, explicit endpoints) and the
//! key expressions of a run.

use std::path::Path;

use anyhow::{anyhow, Context, Result};

/// The key expressions of run `run`.
#[derive(Debug, Clone)]
pub struct Keys {
    prefix: String,
}

impl Keys {
    /// Keys under `pedigree/<run>/`.
    pub fn new(run: &str) -> Keys {
        Keys {
            prefix: format!("pedigree/{run}"),
        }
    }
    /// The manager's liveliness token.
    pub fn manager(&self) -> String {
        format!("{}/manager", self.prefix)
    }
    /// A worker's liveliness token.
    pub fn worker(&self, id: &str) -> String {
        format!("{}/worker/{id}", self.prefix)
    }
    /// Every worker's token.
    pub fn workers(&self) -> String {
        format!("{}/worker/*", self.prefix)
    }
    /// Queryable: claim a job.
    pub fn claim(&self) -> String {
        format!("{}/claim", self.prefix)
    }
    /// Queryable: report a result.
    pub fn report(&self) -> String {
        format!("{}/report", self.prefix)
    }
    /// Queryable: upload a blob.
    pub fn upload(&self) -> String {
        format!("{}/upload", self.prefix)
    }
    /// Queryable: one blob.
    pub fn blob(&self, sha: &str) -> String {
        format!("{}/blob/{sha}", self.prefix)
    }
    /// Every blob.
    pub fn blobs(&self) -> String {
        format!("{}/blob/*", self.prefix)
    }
    /// Publication: a worker's progress.
    pub fn progress(&self, id: &str) -> String {
        format!("{}/progress/{id}", self.prefix)
    }
    /// Every worker's progress.
    pub fn all_progress(&self) -> String {
        format!("{}/progress/*", self.prefix)
    }
}

/// A peer-mode session config: `base` (a JSON5 file with TLS and access
/// control) if given, multicast scouting off, listening only on `listen`
/// and connecting only to `connect`. zenoh's defaults (listen everywhere,
/// multicast) are never what a training cluster wants.
pub fn session_config(
    base: Option<&Path>,
    listen: Option<&str>,
    connect: Option<&str>,
) -> Result<zenoh::Config> {
    let mut c = match base {
        Some(p) => {
            zenoh::Config::from_file(p).map_err(|e| anyhow!("zenoh config {}: {e}", p.display()))?
        }
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("zenoh config `{k}` = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    let list = |e: Option<&str>| -> Result<String> {
        Ok(match e {
            Some(e) => serde_json::to_string(&[e])?,
            None => "[]".into(),
        })
    };
    set(&mut c, "listen/endpoints", list(listen)?)?;
    set(&mut c, "connect/endpoints", list(connect)?)?;
    // A worker started before its manager keeps retrying the connection.
    if connect.is_some() {
        set(&mut c, "connect/timeout_ms", "-1".into()).ok();
    }
    Ok(c)
}

/// Opens a session, naming the endpoint in errors.
pub async fn open(config: zenoh::Config, what: &str) -> Result<zenoh::Session> {
    zenoh::open(config)
        .await
        .map_err(|e| anyhow!("{what}: opening the zenoh session: {e}"))
        .context("is another manager already listening on that endpoint? (--listen)")
}

/// This host's name, for status displays.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "localhost".into())
}
