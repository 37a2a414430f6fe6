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
//!
//! A query sent into a transport that then died may go unanswered for its
//! whole timeout (2 minutes for an upload), long after the link is back.
//! So each session watches the manager's token, and an ask on it is given
//! up the moment that token goes or a newer session replaces it
//! ([`Link::ask`]); the worker asks again once the manager
//! answers.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use tokio::sync::watch;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::sample::SampleKind;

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

/// One zenoh session of the process, the token it declared, and its watch
/// on the manager's token.
struct Incarnation {
    session: zenoh::Session,
    token: LivelinessToken,
    /// Counts the losses of the manager's token on this session, and its
    /// replacement by a newer one: what was asked on it before either
    /// will not be answered.
    lost: Arc<watch::Sender<u64>>,
    /// Kept for as long as the session: dropping it undeclares the watch.
    _manager_watch: Subscriber<()>,
    number: u32,
}

impl Incarnation {
    /// Ends the asks on this session: a newer one is to carry them.
    fn retire(&self) {
        self.lost.send_modify(|n| *n += 1);
    }

    async fn close(self) {
        self.retire();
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
        let current = declare(session, &keys, &keys.worker(id, &session_id, 0), 0).await?;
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

    /// One query to the manager with one reply. `None` when nobody
    /// answered within `timeout`, or as soon as the manager's token went on
    /// the session asked or a newer session replaced it: the caller asks
    /// again once the manager answers, rather than wait out a query that
    /// went nowhere.
    pub async fn ask(
        &self,
        key: &str,
        payload: Vec<u8>,
        timeout: Duration,
    ) -> Result<Option<Vec<u8>>> {
        let (session, mut lost) = {
            let s = self.state.lock().unwrap();
            (s.current.session.clone(), s.current.lost.subscribe())
        };
        let reply = tokio::select! {
            reply = control::ask(&session, key, payload, timeout) => reply?,
            _ = lost.changed() => {
                (self.log)(&format!("lost the manager while asking {key}: asking again once it answers"));
                None
            }
        };
        if reply.is_some() {
            self.heard();
        }
        Ok(reply)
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
        let next = declare(session, &self.keys, &key, number).await?;
        // Only the last session is kept behind the current one: those
        // before it were never answered on either.
        let displaced = {
            let mut s = self.state.lock().unwrap();
            let last = std::mem::replace(&mut s.current, next);
            last.retire();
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

/// Declares `key`'s token on `session` and watches the manager's there.
async fn declare(
    session: zenoh::Session,
    keys: &Keys,
    key: &str,
    number: u32,
) -> Result<Incarnation> {
    let lost = Arc::new(watch::Sender::new(0u64));
    let on_loss = lost.clone();
    let manager_watch = session
        .liveliness()
        .declare_subscriber(keys.manager())
        .callback(move |sample| {
            if sample.kind() == SampleKind::Delete {
                on_loss.send_modify(|n| *n += 1);
            }
        })
        .await
        .map_err(|e| anyhow!("zenoh: {e}"))?;
    let token = session
        .liveliness()
        .declare_token(key)
        .await
        .map_err(|e| anyhow!("zenoh: {e}"))?;
    Ok(Incarnation {
        session,
        token,
        lost,
        _manager_watch: manager_watch,
        number,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Security;

    fn config(listen: Option<&str>, connect: Option<&str>) -> zenoh::Config {
        control::session_config(Security::None, listen, connect).unwrap()
    }

    /// A query the manager holds unanswered ends when the manager's token
    /// goes (as when its transport dies), not when its hour is up, and an
    /// answered one still gets its reply.
    #[test]
    fn an_ask_ends_when_the_manager_s_token_goes() {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let port = std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .unwrap()
                .port();
            let endpoint = format!("tcp/127.0.0.1:{port}");
            let keys = Keys::new("linktest");
            let manager = zenoh::open(config(Some(&endpoint), None)).await.unwrap();
            // Claims are answered; uploads are held, never answered (a
            // dropped query would end the ask at once).
            let held = Arc::new(Mutex::new(Vec::new()));
            let holder = held.clone();
            let _uploads = manager
                .declare_queryable(keys.upload())
                .callback(move |q| holder.lock().unwrap().push(q))
                .await
                .unwrap();
            let _claims = manager
                .declare_queryable(keys.claim())
                .callback(|q| {
                    let _ = zenoh::Wait::wait(q.reply(q.key_expr().clone(), "yes"));
                })
                .await
                .unwrap();
            let token = manager
                .liveliness()
                .declare_token(keys.manager())
                .await
                .unwrap();
            let said = Arc::new(Mutex::new(Vec::<String>::new()));
            let sayer = said.clone();
            let link = Arc::new(
                Link::open(
                    config(None, Some(&endpoint)),
                    "the test manager",
                    keys.clone(),
                    "w0",
                    move |s: &str| sayer.lock().unwrap().push(s.to_string()),
                )
                .await
                .unwrap(),
            );
            // Readiness, with a deadline a loaded machine stays inside.
            let deadline = Instant::now() + Duration::from_secs(60);
            while !link.manager_alive().await.unwrap() {
                assert!(Instant::now() < deadline, "the link never saw the manager");
            }
            let hour = Duration::from_secs(3600);
            let answered = link.ask(&keys.claim(), vec![1], hour).await.unwrap();
            assert_eq!(answered.as_deref(), Some(&b"yes"[..]));

            let asker = link.clone();
            let upload = keys.upload();
            let ask = tokio::spawn(async move { asker.ask(&upload, vec![2], hour).await });
            while held.lock().unwrap().is_empty() {
                assert!(
                    Instant::now() < deadline,
                    "the upload never reached the manager"
                );
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            drop(token);
            // A hang guard only: without the watch the ask lasts its hour.
            let reply = tokio::time::timeout(Duration::from_secs(300), ask)
                .await
                .expect("the ask outlived the manager's token")
                .unwrap()
                .unwrap();
            assert_eq!(reply, None);
            let said = said.lock().unwrap();
            assert!(
                said.iter()
                    .any(|s| s.contains("lost the manager while asking")),
                "{said:?}"
            );
        });
    }
}
