//! The zenoh side shared by the manager and the workers: the session
//! config (mutual TLS with the run's credentials and the manager's access
//! control, peer mode, multicast scouting off, explicit endpoints) and the
//! key expressions of a run.

use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};

use crate::credentials::{Credentials, Role, WORKER_NAME};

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
    /// A worker's liveliness token: its id, its session (what its leases
    /// are bound to, so that a token under the same id from another
    /// session is another token) and which of that session's zenoh
    /// sessions declared it (a worker that reopens its zenoh session
    /// declares the next before it closes the last, so the manager sees
    /// the session alive throughout).
    pub fn worker(&self, id: &str, session: &str, incarnation: u32) -> String {
        format!("{}/worker/{id}/{session}/{incarnation}", self.prefix)
    }
    /// Every worker's token.
    pub fn workers(&self) -> String {
        format!("{}/worker/*/*/*", self.prefix)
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

/// How a session proves who it is and whom it lets in.
#[derive(Debug, Clone, Copy)]
pub enum Security<'a> {
    /// The run's own mutual-TLS credentials ([`crate::credentials`]); the
    /// manager also enforces its access control for run `run`.
    Run {
        /// This end's credential files.
        credentials: &'a Credentials,
        /// The run's name (its key prefix).
        run: &'a str,
    },
    /// A JSON5 zenoh config of the user's own (TLS, access control).
    File(&'a Path),
    /// Plain TCP: whoever reaches the endpoint reads and writes the run.
    None,
}

impl<'a> Security<'a> {
    /// A zenoh config of one's own if given, else the run's credentials if
    /// there are any, else none.
    pub fn of(
        zenoh_config: Option<&'a Path>,
        credentials: Option<&'a Credentials>,
        run: &'a str,
    ) -> Security<'a> {
        match (zenoh_config, credentials) {
            (Some(file), _) => Security::File(file),
            (None, Some(credentials)) => Security::Run { credentials, run },
            (None, None) => Security::None,
        }
    }
}

/// A peer-mode session config: secured by `security`, multicast scouting
/// off, listening only on `listen` and connecting only to `connect`.
/// zenoh's defaults (listen everywhere, multicast) are never what a
/// training cluster wants.
pub fn session_config(
    security: Security,
    listen: Option<&str>,
    connect: Option<&str>,
) -> Result<zenoh::Config> {
    let mut c = match security {
        Security::File(p) => {
            zenoh::Config::from_file(p).map_err(|e| anyhow!("zenoh config {}: {e}", p.display()))?
        }
        Security::Run { .. } | Security::None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("zenoh config `{k}` = {v}: {e}"))
    };
    if let Security::Run { credentials, run } = security {
        for e in listen.iter().chain(connect.iter()) {
            if !e.starts_with("tls/") {
                bail!(
                    "endpoint {e}: the run's credentials are for TLS; write tls/{}",
                    e.split_once('/').map_or(*e, |(_, a)| a)
                );
            }
        }
        let path = |p: &Path| serde_json::to_string(&p.display().to_string());
        let (cert, key) = match credentials.role {
            Role::Manager => ("listen_certificate", "listen_private_key"),
            Role::Worker => ("connect_certificate", "connect_private_key"),
        };
        for (k, v) in [
            ("root_ca_certificate", path(&credentials.ca)?),
            (cert, path(&credentials.cert)?),
            (key, path(&credentials.key)?),
            ("enable_mtls", "true".into()),
        ] {
            set(&mut c, &format!("transport/link/tls/{k}"), v)?;
        }
        match credentials.role {
            Role::Manager => set(&mut c, "access_control", manager_access(run).to_string())?,
            // The run CA signs one server certificate only: the chain is
            // the proof, whatever name the worker dialled.
            Role::Worker => set(
                &mut c,
                "transport/link/tls/verify_name_on_connect",
                "false".into(),
            )?,
        }
    }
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

/// The manager's access control: peers holding the run's worker
/// certificate may claim, report, upload, read blobs, publish progress,
/// declare their token and watch the manager's; only the manager answers
/// and nothing else passes, in either direction.
fn manager_access(run: &str) -> serde_json::Value {
    let k = Keys::new(run);
    let asks = [k.claim(), k.report(), k.upload(), k.blobs()];
    let rule = |id: &str, messages: &[&str], flow: &str, keys: Vec<String>| {
        serde_json::json!({
            "id": id, "messages": messages, "flows": [flow],
            "permission": "allow", "key_exprs": keys,
        })
    };
    serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [
            rule("worker-asks", &["query"], "ingress", asks.to_vec()),
            rule("worker-progress", &["put"], "ingress", vec![k.all_progress()]),
            rule("worker-token", &["liveliness_token"], "ingress", vec![format!("{}/worker/**", k.prefix)]),
            rule("worker-watches", &["declare_liveliness_subscriber", "liveliness_query"], "ingress", vec![k.manager()]),
            rule("manager-answers", &["reply"], "egress", asks.to_vec()),
            rule("manager-token", &["liveliness_token"], "egress", vec![k.manager()]),
            rule("manager-declares", &["declare_queryable", "declare_subscriber", "declare_liveliness_subscriber"], "egress", vec![format!("{}/**", k.prefix)]),
        ],
        "subjects": [{ "id": "workers", "cert_common_names": [WORKER_NAME] }],
        "policies": [{
            "rules": ["worker-asks", "worker-progress", "worker-token", "worker-watches",
                      "manager-answers", "manager-token", "manager-declares"],
            "subjects": ["workers"],
        }],
    })
}

/// Opens a session, naming the endpoint in errors.
pub async fn open(config: zenoh::Config, what: &str) -> Result<zenoh::Session> {
    zenoh::open(config)
        .await
        .map_err(|e| anyhow!("{what}: opening the zenoh session: {e}"))
        .context("is another manager already listening on that endpoint? (--listen)")
}

/// One query with one reply; `None` when nobody answered within
/// `timeout` (a query nobody answers ends with no reply, not an error).
pub async fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Vec<u8>,
    timeout: std::time::Duration,
) -> Result<Option<Vec<u8>>> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(timeout)
        .await
        .map_err(|e| anyhow!("zenoh query {key}: {e}"))?;
    while let Ok(r) = replies.recv_async().await {
        if let Ok(sample) = r.result() {
            return Ok(Some(sample.payload().to_bytes().into_owned()));
        }
    }
    Ok(None)
}

/// Whether the manager of `keys`' run shows its liveliness token within a
/// second.
pub async fn manager_alive(session: &zenoh::Session, keys: &Keys) -> Result<bool> {
    let replies = session
        .liveliness()
        .get(keys.manager())
        .timeout(std::time::Duration::from_secs(1))
        .await
        .map_err(|e| anyhow!("zenoh: {e}"))?;
    Ok(matches!(replies.recv_async().await, Ok(r) if r.result().is_ok()))
}

/// This host's name, for status displays.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "localhost".into())
}
