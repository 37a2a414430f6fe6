//! The connections the manager refuses, logged for the operator: each
//! stranger's address once, each kind zenoh reports once, then a count a
//! minute.
//!
//! Two sources. The manager's front door ([`crate::front`]) refuses what
//! is not a TLS ClientHello and knows who sent it
//! ([`StrangerLog::record_from`]). What passes it and then fails zenoh's
//! mutual TLS (a certificate of another CA) zenoh 1.10 refuses
//! inside its link layer and says only as a `tracing` warning from
//! `zenoh_link_tls`, without the peer's address; so this is also a
//! `tracing` layer that hears those warnings and sorts them by kind
//! ([`StrangerLog::record`]). The manager's loop calls
//! [`StrangerLog::flush_if_due`] on its tick. Nothing else of zenoh's
//! logging is printed.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use tracing::field::{Field, Visit};
use tracing::level_filters::LevelFilter;
use tracing::{Event, Level, Metadata, Subscriber};
use tracing_subscriber::layer::{Context, Layer, SubscriberExt};

/// How often a count of refusals is logged, at most.
pub const SUMMARY_EVERY: Duration = Duration::from_secs(60);

/// New strangers' addresses said in full per [`SUMMARY_EVERY`]; the rest
/// are counted (a flood from many addresses stays a few lines).
pub const ADDRESSES_SAID_PER_SUMMARY: usize = 20;

/// Addresses remembered as already said; past it, new ones are counted.
const ADDRESSES_REMEMBERED: usize = 4096;

/// The `tracing` targets whose warnings are refused connections.
const LINK_TARGETS: [&str; 2] = ["zenoh_link_tls", "zenoh_link_tcp"];

/// Why a connection was refused, as far as zenoh's message tells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Refusal {
    /// A TLS handshake begun and never finished in zenoh's time.
    UnfinishedHandshake,
    /// A peer of another CA: its certificate is not the run CA's, or it
    /// does not trust the manager's.
    ForeignCertificate,
    /// Bytes that are not TLS: plain TCP, a zenoh client without TLS, garbage.
    NotTls,
    /// Closed before its TLS handshake was done (a scan, a flood).
    ClosedEarly,
    /// More connections awaiting their hello than one address may hold
    /// ([`crate::front::MAX_PENDING_PER_ADDRESS`]).
    TooManyPending,
    /// Any other failure while accepting a link.
    Other,
}

impl Refusal {
    /// Sorts one of zenoh's accept warnings.
    pub fn of(message: &str) -> Refusal {
        let m = message.to_ascii_lowercase();
        if m.contains("timeout during tls handshake") {
            Refusal::UnfinishedHandshake
        } else if m.contains("certificate")
            || m.contains("unknownissuer")
            || m.contains("unknownca")
            || m.contains("alert")
        {
            Refusal::ForeignCertificate
        } else if m.contains("corrupt message") || m.contains("invalidcontenttype") {
            Refusal::NotTls
        } else if m.contains("eof") || m.contains("reset by peer") || m.contains("broken pipe") {
            Refusal::ClosedEarly
        } else {
            Refusal::Other
        }
    }

    /// Its words in the log, in the singular.
    pub fn describe(self) -> &'static str {
        match self {
            Refusal::UnfinishedHandshake => "a TLS handshake left unfinished",
            Refusal::ForeignCertificate => "a certificate of another CA",
            Refusal::NotTls => "not TLS (plain TCP or garbage)",
            Refusal::ClosedEarly => "closed before its TLS handshake",
            Refusal::TooManyPending => "more unfinished handshakes than one address may hold",
            Refusal::Other => "another link error",
        }
    }

    /// Its label on the `pedigree_manager_refused_connections_total` counter.
    pub fn label(self) -> &'static str {
        match self {
            Refusal::UnfinishedHandshake => "unfinished_handshake",
            Refusal::ForeignCertificate => "foreign_certificate",
            Refusal::NotTls => "not_tls",
            Refusal::ClosedEarly => "closed_early",
            Refusal::TooManyPending => "too_many_pending",
            Refusal::Other => "other",
        }
    }
}

#[derive(Default)]
struct Tally {
    /// Since the last summary line.
    recent: BTreeMap<Refusal, u64>,
    total: u64,
    /// Kinds (of refusals without an address) already logged in full once.
    said: BTreeSet<Refusal>,
    /// Addresses already logged in full once.
    said_addresses: BTreeSet<IpAddr>,
    /// Addresses said in full since the last summary.
    addresses_said_now: usize,
    /// Addresses of the refusals counted since the last summary.
    recent_addresses: BTreeSet<IpAddr>,
    /// Lines waiting for the next flush (the layer does not print: it may
    /// run inside zenoh's accept loop).
    first_lines: Vec<String>,
    last_summary: Option<Instant>,
}

/// The manager's log of refused connections; one per process.
#[derive(Clone)]
pub struct StrangerLog {
    who: &'static str,
    tally: Arc<Mutex<Tally>>,
}

impl StrangerLog {
    /// Installs the layer as the process's `tracing` subscriber (once; a
    /// later call returns the same log) and returns its handle. `who`
    /// begins each line (`manager`).
    pub fn install(who: &'static str) -> StrangerLog {
        static LOG: OnceLock<StrangerLog> = OnceLock::new();
        LOG.get_or_init(|| {
            let log = StrangerLog::new(who);
            let subscriber = tracing_subscriber::registry().with(log.clone());
            // Another subscriber already set (an embedding program) keeps
            // its own: then nothing is counted here, which is its choice.
            let _ = tracing::subscriber::set_global_default(subscriber);
            log
        })
        .clone()
    }

    /// A log not installed anywhere: tests feed it with [`StrangerLog::record`].
    pub fn new(who: &'static str) -> StrangerLog {
        StrangerLog {
            who,
            tally: Arc::new(Mutex::new(Tally::default())),
        }
    }

    /// Counts one refusal with zenoh's message.
    pub fn record(&self, message: &str) {
        self.record_said_by("zenoh", message);
    }

    /// Counts one refusal that `source` (zenoh, or the front door's own
    /// accept) reported as `message`, without the peer's address.
    pub fn record_said_by(&self, source: &str, message: &str) {
        let kind = Refusal::of(message);
        let mut t = self.count(kind);
        if t.said.insert(kind) {
            let line = format!(
                "{}: refused a connection: {} ({source}: {}; it does not say from where). \
                 Further refusals are counted, one line a minute at most",
                self.who,
                kind.describe(),
                message.trim_end_matches(". Hint: increase the system open file limit.")
            );
            t.first_lines.push(line);
        } else {
            *t.recent.entry(kind).or_default() += 1;
        }
    }

    /// Counts one connection refused before zenoh saw it, from `peer`.
    pub fn record_from(&self, peer: SocketAddr, kind: Refusal) {
        let mut t = self.count(kind);
        let ip = peer.ip();
        let new = !t.said_addresses.contains(&ip)
            && t.said_addresses.len() < ADDRESSES_REMEMBERED
            && t.addresses_said_now < ADDRESSES_SAID_PER_SUMMARY;
        if new {
            t.said_addresses.insert(ip);
            t.addresses_said_now += 1;
            let line = format!(
                "{}: refused a connection from {peer}: {}. Further refusals from {ip} are counted, one line a minute at most",
                self.who,
                kind.describe(),
            );
            t.first_lines.push(line);
        } else {
            *t.recent.entry(kind).or_default() += 1;
            if t.recent_addresses.len() < ADDRESSES_REMEMBERED {
                t.recent_addresses.insert(ip);
            }
        }
    }

    /// One more refusal of `kind` in the counter and the total; the tally
    /// for the caller to log it in.
    fn count(&self, kind: Refusal) -> std::sync::MutexGuard<'_, Tally> {
        metrics::counter!("pedigree_manager_refused_connections_total", "kind" => kind.label())
            .increment(1);
        let mut t = self.tally.lock().unwrap_or_else(|e| e.into_inner());
        t.total += 1;
        t
    }

    /// The lines due now: each kind's first refusal, and a count of the
    /// rest once [`SUMMARY_EVERY`] has passed since the last count.
    pub fn due(&self, now: Instant) -> Vec<String> {
        self.lines(now, false)
    }

    /// The lines due at `now`; with `all`, the count so far whether or not
    /// a minute has passed.
    fn lines(&self, now: Instant, all: bool) -> Vec<String> {
        let mut t = self.tally.lock().unwrap_or_else(|e| e.into_inner());
        let mut lines = std::mem::take(&mut t.first_lines);
        let last = *t.last_summary.get_or_insert(now);
        let over = now.duration_since(last);
        if over >= SUMMARY_EVERY || (all && !t.recent.is_empty()) {
            if !t.recent.is_empty() {
                lines.push(summary(self.who, &t, over));
            }
            t.end_window(now);
        }
        lines
    }

    /// Prints what is due (the manager's tick).
    pub fn flush_if_due(&self) {
        for line in self.due(Instant::now()) {
            eprintln!("{line}");
        }
    }

    /// Prints what is due and any count not yet printed (at exit).
    pub fn flush(&self) {
        for line in self.lines(Instant::now(), true) {
            eprintln!("{line}");
        }
    }

    /// Refusals counted since the process started.
    pub fn total(&self) -> u64 {
        self.tally.lock().unwrap_or_else(|e| e.into_inner()).total
    }
}

impl Tally {
    fn end_window(&mut self, now: Instant) {
        self.recent.clear();
        self.recent_addresses.clear();
        self.addresses_said_now = 0;
        self.last_summary = Some(now);
    }
}

fn summary(who: &str, t: &Tally, over: Duration) -> String {
    let (recent, total) = (&t.recent, t.total);
    let n: u64 = recent.values().sum();
    let mut line = format!(
        "{who}: refused {n} more connection{} in the last {:.0} s:",
        if n == 1 { "" } else { "s" },
        over.as_secs_f64()
    );
    for (i, (kind, k)) in recent.iter().enumerate() {
        let _ = write!(
            line,
            "{} {k} {}",
            if i == 0 { "" } else { "," },
            kind.describe()
        );
    }
    if !t.recent_addresses.is_empty() {
        let k = t.recent_addresses.len();
        let _ = write!(line, "; from {k} address{}", if k == 1 { "" } else { "es" });
    }
    let _ = write!(line, " ({total} since the manager started)");
    line
}

fn is_link_warning(meta: &Metadata<'_>) -> bool {
    *meta.level() <= Level::WARN && LINK_TARGETS.iter().any(|t| meta.target().starts_with(t))
}

impl<S: Subscriber> Layer<S> for StrangerLog {
    fn register_callsite(&self, meta: &'static Metadata<'static>) -> tracing::subscriber::Interest {
        // Decided once per call site, so zenoh's trace lines cost nothing.
        if is_link_warning(meta) {
            tracing::subscriber::Interest::always()
        } else {
            tracing::subscriber::Interest::never()
        }
    }

    fn enabled(&self, meta: &Metadata<'_>, _: Context<'_, S>) -> bool {
        is_link_warning(meta)
    }

    fn max_level_hint(&self) -> Option<LevelFilter> {
        Some(LevelFilter::WARN)
    }

    fn on_event(&self, event: &Event<'_>, _: Context<'_, S>) {
        if !is_link_warning(event.metadata()) {
            return;
        }
        let mut message = Message::default();
        event.record(&mut message);
        self.record(&message.0);
    }
}

/// The `message` field of an event.
#[derive(Default)]
struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0 = value.to_string();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenohs_accept_warnings_are_sorted_by_kind() {
        let hint = ". Hint: increase the system open file limit.";
        for (message, kind) in [
            ("Timeout during TLS handshake", Refusal::UnfinishedHandshake),
            (
                "invalid peer certificate: UnknownIssuer",
                Refusal::ForeignCertificate,
            ),
            (
                "received fatal alert: UnknownCA",
                Refusal::ForeignCertificate,
            ),
            (
                "received corrupt message of type InvalidContentType",
                Refusal::NotTls,
            ),
            ("tls handshake eof", Refusal::ClosedEarly),
            (
                "Connection reset by peer (os error 104)",
                Refusal::ClosedEarly,
            ),
            ("Too many open files (os error 24)", Refusal::Other),
        ] {
            assert_eq!(Refusal::of(&format!("{message}{hint}")), kind, "{message}");
        }
    }

    #[test]
    fn each_kind_is_said_once_and_the_rest_counted_once_a_minute() {
        let log = StrangerLog::new("manager");
        let t0 = Instant::now();
        assert!(log.due(t0).is_empty());
        for _ in 0..200 {
            log.record("Timeout during TLS handshake. Hint: increase the system open file limit.");
        }
        log.record("received corrupt message of type InvalidContentType");
        log.record_said_by(
            "the front door's accept",
            "Too many open files (os error 24)",
        );
        let first = log.due(t0 + Duration::from_secs(1));
        assert_eq!(first.len(), 3, "{first:?}");
        assert!(
            first[2].contains("(the front door's accept: Too many open files (os error 24);"),
            "{first:?}"
        );
        assert!(
            first[0].contains("a TLS handshake left unfinished"),
            "{first:?}"
        );
        assert!(!first[0].contains("Hint"), "{first:?}");
        assert!(first[1].contains("not TLS"), "{first:?}");
        // Within the minute: the 199 others wait.
        assert!(log.due(t0 + Duration::from_secs(30)).is_empty());
        let counted = log.due(t0 + SUMMARY_EVERY);
        assert_eq!(counted.len(), 1, "{counted:?}");
        assert!(
            counted[0].contains("refused 199 more connections in the last 60 s: 199 a TLS handshake left unfinished (202 since"),
            "{counted:?}"
        );
        // Nothing new: nothing said.
        assert!(log.due(t0 + SUMMARY_EVERY * 3).is_empty());
        assert_eq!(log.total(), 202);
    }

    #[test]
    fn each_strangers_address_is_said_once_and_a_flood_of_addresses_is_counted() {
        let log = StrangerLog::new("manager");
        let t0 = Instant::now();
        let peer = |i: u32| SocketAddr::from((std::net::Ipv4Addr::from(0x0a00_0000 + i), 40_000));
        for _ in 0..50 {
            log.record_from(peer(1), Refusal::NotTls);
        }
        for i in 2..100 {
            log.record_from(peer(i), Refusal::ClosedEarly);
        }
        let first = log.due(t0);
        assert_eq!(first.len(), ADDRESSES_SAID_PER_SUMMARY, "{first:?}");
        assert!(
            first[0].contains("from 10.0.0.1:40000: not TLS"),
            "{first:?}"
        );
        let counted = log.due(t0 + SUMMARY_EVERY);
        assert_eq!(counted.len(), 1, "{counted:?}");
        // 49 more from the first address, and the 79 others not said.
        assert!(
            counted[0].contains("refused 128 more connections")
                && counted[0].contains("from 80 addresses"),
            "{counted:?}"
        );
        // A new window says new addresses again.
        log.record_from(peer(500), Refusal::NotTls);
        assert_eq!(log.due(t0 + SUMMARY_EVERY).len(), 1);
    }

    #[test]
    fn the_layer_hears_link_warnings_and_nothing_else() {
        let log = StrangerLog::new("manager");
        let subscriber = tracing_subscriber::registry().with(log.clone());
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(target: "zenoh_link_tls::unicast", "{}. Hint: increase the system open file limit.", "Timeout during TLS handshake");
            tracing::debug!(target: "zenoh_link_tls::unicast", "Accepted TLS connection");
            tracing::warn!(target: "zenoh_transport::unicast", "something else");
        });
        assert_eq!(log.total(), 1);
        let lines = log.due(Instant::now());
        assert_eq!(lines.len(), 1, "{lines:?}");
        assert!(
            lines[0].contains("zenoh: Timeout during TLS handshake;"),
            "{lines:?}"
        );
    }
}
