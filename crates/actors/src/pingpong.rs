//! The transport's floor: a bare iceoryx2 ping-pong between two processes
//! with the wake-up the actors use (pub/sub + event, blocking wait set), and
//! no work between messages. `pedigree bench pipeline` runs it beside the
//! process graph so the graph's batch round trip can be read against it.

use std::time::Duration;

use anyhow::{anyhow, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::ipc::{self, Ipc};
use crate::metrics::percentile;

struct Ends {
    publisher: Publisher<Ipc, [u8], u64>,
    subscriber: Subscriber<Ipc, [u8], u64>,
    notifier: Notifier<Ipc>,
    listener: Listener<Ipc>,
}

fn ends(node: &Node<Ipc>, tag: &str, send: &str, recv: &str, bytes: usize) -> Result<Ends> {
    let pubsub = |stream: &str| {
        let name =
            ServiceName::new(&format!("pedigree/{tag}/{stream}")).map_err(|e| anyhow!("{e:?}"))?;
        node.service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<u64>()
            .open_or_create()
            .map_err(|e| anyhow!("ping-pong service {stream}: {e:?}"))
    };
    let event = |stream: &str| {
        let name =
            ServiceName::new(&format!("pedigree/{tag}/{stream}")).map_err(|e| anyhow!("{e:?}"))?;
        node.service_builder(&name)
            .event()
            .open_or_create()
            .map_err(|e| anyhow!("ping-pong event {stream}: {e:?}"))
    };
    let (s, r) = (pubsub(send)?, pubsub(recv)?);
    let (se, re) = (event(send)?, event(recv)?);
    Ok(Ends {
        publisher: s
            .publisher_builder()
            .initial_max_slice_len(bytes)
            .create()
            .map_err(|e| anyhow!("{e:?}"))?,
        subscriber: r
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow!("{e:?}"))?,
        notifier: ipc::notifier(&se, "ping-pong")?,
        listener: ipc::listener(&re, "ping-pong")?,
    })
}

impl Ends {
    fn send(&self, seq: u64, bytes: usize) -> Result<()> {
        let mut s = self
            .publisher
            .loan_slice(bytes)
            .map_err(|e| anyhow!("{e:?}"))?;
        *s.user_header_mut() = seq;
        s.send().map_err(|e| anyhow!("{e:?}"))?;
        self.notifier.notify().map_err(|e| anyhow!("{e:?}"))?;
        Ok(())
    }

    /// Blocks on a wait set until a message comes (its seq), or `timeout`
    /// passes (`None`).
    fn wait(&self, waitset: &WaitSet<Ipc>, timeout: Duration) -> Result<Option<u64>> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(s) = self.subscriber.receive().map_err(|e| anyhow!("{e:?}"))? {
                return Ok(Some(*s.user_header()));
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            ipc::wait_once(waitset, &self.listener, left)?;
        }
    }
}

/// Computes (does not sleep) for `d`: the other side's wait is then as long
/// as it is in the graph, where a sim steps its envs between batches and a
/// long-idle core wakes slower than one that just went to sleep.
pub fn work(d: Duration) {
    let end = ipc::monotonic_ns() + d.as_nanos() as u64;
    let mut x = 0u64;
    while ipc::monotonic_ns() < end {
        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
    }
}

/// The answering side: works `busy` on every ping, then echoes it; ends
/// when none comes for `idle`.
pub fn serve(tag: &str, bytes: usize, busy: Duration, idle: Duration) -> Result<()> {
    let node = ipc::node(&format!("pedigree-pong-{}", std::process::id()))?;
    let ends = ends(&node, tag, "pong", "ping", bytes)?;
    let waitset = ipc::waitset()?;
    let _g = waitset
        .attach_notification(&ends.listener)
        .map_err(|e| anyhow!("{e:?}"))?;
    while let Some(seq) = ends.wait(&waitset, idle)? {
        work(busy);
        ends.send(seq, bytes)?;
    }
    Ok(())
}

/// The asking side: `rounds` round trips (after the server answers the
/// first), each followed by `busy` of work; returns the round trip less the
/// server's `server_busy`, (p50, p99) in µs.
pub fn ping(
    tag: &str,
    bytes: usize,
    rounds: usize,
    busy: Duration,
    server_busy: Duration,
) -> Result<(f64, f64)> {
    let node = ipc::node(&format!("pedigree-ping-{}", std::process::id()))?;
    let ends = ends(&node, tag, "ping", "pong", bytes)?;
    let waitset = ipc::waitset()?;
    let _g = waitset
        .attach_notification(&ends.listener)
        .map_err(|e| anyhow!("{e:?}"))?;
    // Until the server is up, pings go unanswered: resend.
    let mut answered = false;
    for _ in 0..200 {
        ends.send(0, bytes)?;
        if ends.wait(&waitset, Duration::from_millis(50))?.is_some() {
            answered = true;
            break;
        }
    }
    if !answered {
        return Err(anyhow!("ping-pong: the server never answered"));
    }
    while ends
        .subscriber
        .receive()
        .map_err(|e| anyhow!("{e:?}"))?
        .is_some()
    {}
    let mut rtt = Vec::with_capacity(rounds);
    for seq in 1..=rounds as u64 {
        let t0 = ipc::monotonic_ns();
        ends.send(seq, bytes)?;
        loop {
            match ends.wait(&waitset, Duration::from_secs(5))? {
                Some(s) if s == seq => break,
                Some(_) => continue,
                None => return Err(anyhow!("ping-pong: no answer to ping {seq}")),
            }
        }
        let ns = (ipc::monotonic_ns() - t0).saturating_sub(server_busy.as_nanos() as u64);
        rtt.push(ns as f64 / 1e3);
        work(busy);
    }
    rtt.sort_by(f64::total_cmp);
    Ok((percentile(&rtt, 0.5), percentile(&rtt, 0.99)))
}
