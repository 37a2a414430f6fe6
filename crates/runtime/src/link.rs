//! A worker's line to its manager: one zenoh session at a time, opened
//! anew when the manager has gone unheard for longer than zenoh's lease.
//!
//! Why: zenoh 1.10 reconnects a peer once, and a link that comes back
//! while the manager still holds the old transport of the same zenoh id
//! can leave the worker connected and deaf (its liveliness queries
//! unanswered) until the manager exits; `tests/cluster.rs`'s cut-link test
//! met it about once in 16 runs. A new zenoh session has a new zenoh id,
//! so it cannot meet a stale transport. The leases stay the worker's: they
//! are bound to its own session id, which every zenoh session of the
//! process declares in its token, each under the next incarnation number
//! (see [`Keys::worker`]). The new token is declared before the old
//! session closes, and the old one closes only once the manager has
//! answered on the new one, so the manager never sees the worker's last
//! token go while the worker lives.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use zenoh::liveliness::LivelinessToken;

use crate::control::{self, Keys};

/// Silence after which the zenoh session is opened anew: zenoh's default
/// lease (10 s), by when zenoh itself has seen a dead link and reconnected
/// if it could, and a margin.
pub const SILENCE: Duration = Duration::from_secs(15);

/// How often [`Link::watch`] asks for the manager's token while nothing
/// else has been heard from it.
const PROBE_EVERY: Duration = Duration::from_secs(3);

/// How long closing a session may take (a dead link has nothing to say).
const CLOSE_TIMEOUT: Duration = Duration::from_secs(5);

/// One zenoh session of the process, and the token it declared.
struct Incarnation {
    session: zenoh::Session,
    token: LivelinessToken,
    number: u32,
}

impl Incarnation {
    async fn close(self) {
        drop(self.token);
        let _ = tokio::time::timeout(CLOSE_TIMEOUT, self.session.close()).await;
    }
}

struct State {
    current: Incarnation,
    /// The session before `current`, kept until the manager answers on
    /// `current`, so the worker always holds a token the manager has seen.
    retired: Option<Incarnation>,
    last_heard: Instant,
    last_opened: Instant,
    /// Sessions opened since the manager last answered on the current
    /// one: the first is said, the rest only counted.
    opened_in_silence: u32,
}

/// A worker's zenoh session, reopened when the manager goes unheard.
pub struct Link {
    config: zenoh::Config,
    what: String,
    log: Box<dyn Fn(&str) + Send + Sync>,
    keys: Keys,
    id: String,
    session_id: String,
    state: Mutex<State>,
}

impl Link {
    /// Opens the first session and declares the token of worker `id`.
    /// `what` names the endpoint in errors; `log` says what the link does.
    pub async fn open(
        config: zenoh::Config,
        what: &str,
        keys: Keys,
        id: &str,
        log: impl Fn(&str) + Send + Sync + 'static,
    ) -> Result<Link> {
        let session = control::open(config.clone(), what).await?;
        // The first zenoh session's id is the process's: random, and what
        // its leases are bound to for as long as it lives.
        let session_id = session.zid().to_string();
        let current = declare(session, &keys.worker(id, &session_id, 0), 0).await?;
        let now = Instant::now();
        Ok(Link {
            config,
            what: what.to_string(),
            log: Box::new(log),
            keys,
            id: id.to_string(),
            session_id,
            state: Mutex::new(State {
                current,
                retired: None,
                last_heard: now,
                last_opened: now,
                opened_in_silence: 0,
            }),
        })
    }

    /// The session to ask and publish on now.
    pub fn session(&self) -> zenoh::Session {
        self.state.lock().unwrap().current.session.clone()
    }

    /// The id the worker's leases are bound to (its claims carry it).
    pub fn session_id(&self) -> &str {
        &self.session_id
    }

    /// Something came from the manager (perhaps on the session before the
    /// current one, so it closes nothing: [`Link::manager_alive`] does).
    pub fn heard(&self) {
        self.state.lock().unwrap().last_heard = Instant::now();
    }

    /// Whether the manager's token shows within a second on the current
    /// session. A yes closes the session before it, if one is kept.
    pub async fn manager_alive(&self) -> Result<bool> {
        let session = self.session();
        if !control::manager_alive(&session, &self.keys).await? {
            return Ok(false);
        }
        let (retired, recovered) = {
            let mut s = self.state.lock().unwrap();
            let silent = s.last_heard.elapsed();
            s.last_heard = Instant::now();
            if s.current.session.zid() != session.zid() {
                // A new session came while this one was asked: it is the
                // new one's answer that lets the last one go.
                return Ok(true);
            }
            let recovered = (s.opened_in_silence > 0).then_some((
                s.current.number,
                s.opened_in_silence,
                silent,
            ));
            s.opened_in_silence = 0;
            (s.retired.take(), recovered)
        };
        if let Some((number, opened, silent)) = recovered {
            (self.log)(&format!(
                "the manager answered on zenoh session {number} ({} s after it was last heard; {opened} new session(s) opened meanwhile)",
                silent.as_secs()
            ));
        }
        if let Some(old) = retired {
            old.close().await;
        }
        Ok(true)
    }

    /// Opens the next session when the manager has been unheard for
    /// [`SILENCE`] (and no session was opened within as long); the first
    /// of a silence is said, the rest counted. Whether it did.
    pub async fn reopen_if_silent(&self) -> Result<bool> {
        let (number, silent_s, first) = {
            let mut s = self.state.lock().unwrap();
            let now = Instant::now();
            if now - s.last_heard < SILENCE || now - s.last_opened < SILENCE {
                return Ok(false);
            }
            s.last_opened = now;
            s.opened_in_silence += 1;
            (
                s.current.number + 1,
                (now - s.last_heard).as_secs_f64(),
                s.opened_in_silence == 1,
            )
        };
        if first {
            (self.log)(&format!(
                "the manager has not answered for {silent_s:.0} s: opening zenoh session {number} (and another every {} s while it stays silent)",
                SILENCE.as_secs()
            ));
        }
        let session = control::open(self.config.clone(), &self.what).await?;
        let key = self.keys.worker(&self.id, &self.session_id, number);
        let next = declare(session, &key, number).await?;
        // Only the last session is kept behind the current one: those
        // before it were never answered on either.
        let displaced = {
            let mut s = self.state.lock().unwrap();
            let last = std::mem::replace(&mut s.current, next);
            s.retired.replace(last)
        };
        if let Some(old) = displaced {
            old.close().await;
        }
        Ok(true)
    }

    /// Runs until aborted: asks for the manager's token every few seconds
    /// while nothing else was heard (or a session waits to be closed), and
    /// reopens the session after [`SILENCE`]. A failure to open is logged
    /// and tried again.
    pub async fn watch(self: Arc<Self>) {
        loop {
            tokio::time::sleep(PROBE_EVERY).await;
            let probe = {
                let s = self.state.lock().unwrap();
                s.last_heard.elapsed() >= PROBE_EVERY || s.retired.is_some()
            };
            if !probe || matches!(self.manager_alive().await, Ok(true)) {
                continue;
            }
            if let Err(e) = self.reopen_if_silent().await {
                (self.log)(&format!("{e:#}"));
            }
        }
    }

    /// Closes every session the link holds.
    pub async fn close(&self) {
        let (retired, current) = {
            let mut s = self.state.lock().unwrap();
            (s.retired.take(), s.current.session.clone())
        };
        if let Some(old) = retired {
            old.close().await;
        }
        let _ = tokio::time::timeout(CLOSE_TIMEOUT, current.close()).await;
    }
}

async fn declare(session: zenoh::Session, key: &str, number: u32) -> Result<Incarnation> {
    let token = session
        .liveliness()
        .declare_token(key)
        .await
        .map_err(|e| anyhow!("zenoh: {e}"))?;
    Ok(Incarnation {
        session,
        token,
        number,
    })
}
