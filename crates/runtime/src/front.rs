//! The manager's front door: it owns the run's public TLS port, takes in
//! every connection at once, and hands zenoh (listening on loopback only)
//! just those that open with a TLS ClientHello in time.
//!
//! Why not let zenoh listen there itself: zenoh 1.10's TLS listener sleeps
//! 100 ms after every handshake that fails, so a stranger's flood queues
//! ahead of a real worker that dials, and zenoh never says who a refused
//! peer was. Here a connection that sends anything but TLS, closes before
//! its ClientHello, or sits on it is dropped before zenoh sees it, logged
//! with its address ([`StrangerLog::record_from`]), and one address can
//! hold only [`MAX_PENDING_PER_ADDRESS`] connections that have not yet
//! sent their hello. The TLS itself (mutual, with the run's CA) is still
//! zenoh's: the bytes pass through unread after the first record.

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, Context, Result};
use tokio::io::AsyncReadExt;
use tokio::net::{TcpListener, TcpStream};

use crate::strangers::{Refusal, StrangerLog};

/// How long a connection may take to send its ClientHello (zenoh's own
/// TLS handshake timeout is 10 s).
pub const HELLO_TIMEOUT: Duration = Duration::from_secs(10);

/// Connections one address may hold open before their ClientHello.
pub const MAX_PENDING_PER_ADDRESS: usize = 16;

/// The largest TLS record (2^14 bytes of plaintext, and room for the
/// expansion the record layer allows).
const MAX_RECORD: usize = 16_384 + 2_048;

/// A front door that is listening: zenoh's endpoint behind it, and the
/// task that serves it (stopped when dropped).
pub struct Front {
    /// The loopback endpoint zenoh listens on (`tls/127.0.0.1:PORT`).
    pub inner: String,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Front {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// The address of a `tls/HOST:PORT` endpoint when a front door can stand
/// there; `None` for other transports and for endpoints that carry zenoh
/// options of their own (`?…`, `#…`), which zenoh keeps.
pub fn public_address(listen: &str) -> Option<&str> {
    let address = listen.strip_prefix("tls/")?;
    (!address.contains(['?', '#'])).then_some(address)
}

/// Binds `address` (`HOST:PORT`) and serves it; zenoh is to listen on the
/// returned [`Front::inner`].
pub async fn open(address: &str, strangers: StrangerLog) -> Result<Front> {
    let public = tokio::net::lookup_host(address)
        .await
        .with_context(|| format!("resolving {address}"))?
        .next()
        .ok_or_else(|| anyhow!("{address} resolves to no address"))?;
    let listener = TcpListener::bind(public).await.with_context(|| {
        format!("listening on {public} (is another manager already listening there? --listen)")
    })?;
    // A free loopback port for zenoh: bound and let go, so zenoh can take it.
    let inner_port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("finding a free loopback port for zenoh")?
        .port();
    let inner: SocketAddr = ([127, 0, 0, 1], inner_port).into();
    let pending = Arc::new(Mutex::new(HashMap::new()));
    let task = tokio::spawn(async move {
        loop {
            let (stream, peer) = match listener.accept().await {
                Ok(x) => x,
                Err(e) => {
                    // Out of file descriptors, most likely: say so, breathe.
                    strangers.record_said_by("the front door's accept", &e.to_string());
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                }
            };
            let Some(slot) = Pending::take(&pending, peer.ip()) else {
                strangers.record_from(peer, Refusal::TooManyPending);
                continue;
            };
            let strangers = strangers.clone();
            tokio::spawn(async move {
                if let Err(kind) = admit(stream, inner, slot).await {
                    strangers.record_from(peer, kind);
                }
            });
        }
    });
    Ok(Front {
        inner: format!("tls/{inner}"),
        task,
    })
}

/// One address's connections that have not yet sent their hello.
struct Pending {
    table: Arc<Mutex<HashMap<IpAddr, usize>>>,
    ip: IpAddr,
}

impl Pending {
    fn take(table: &Arc<Mutex<HashMap<IpAddr, usize>>>, ip: IpAddr) -> Option<Pending> {
        let mut t = table.lock().unwrap_or_else(|e| e.into_inner());
        let n = t.entry(ip).or_default();
        if *n >= MAX_PENDING_PER_ADDRESS {
            return None;
        }
        *n += 1;
        Some(Pending {
            table: table.clone(),
            ip,
        })
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        let mut t = self.table.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(n) = t.get_mut(&self.ip) {
            *n -= 1;
            if *n == 0 {
                t.remove(&self.ip);
            }
        }
    }
}

/// Reads the first TLS record; if it is a ClientHello, joins the peer to
/// zenoh's listener for the rest of its life.
async fn admit(mut outer: TcpStream, inner: SocketAddr, slot: Pending) -> Result<(), Refusal> {
    let hello = tokio::time::timeout(HELLO_TIMEOUT, read_client_hello(&mut outer))
        .await
        .map_err(|_| Refusal::UnfinishedHandshake)??;
    drop(slot);
    let _ = outer.set_nodelay(true);
    let mut zenoh = TcpStream::connect(inner)
        .await
        .map_err(|_| Refusal::Other)?;
    let _ = zenoh.set_nodelay(true);
    tokio::io::AsyncWriteExt::write_all(&mut zenoh, &hello)
        .await
        .map_err(|_| Refusal::Other)?;
    // Either side ending (a close, a reset, zenoh dropping a link whose
    // lease ran out) ends the link, so a peer that vanished leaves nothing
    // behind; none of that is a refusal.
    let (mut outer_read, mut outer_write) = outer.into_split();
    let (mut zenoh_read, mut zenoh_write) = zenoh.into_split();
    tokio::select! {
        _ = tokio::io::copy(&mut outer_read, &mut zenoh_write) => {}
        _ = tokio::io::copy(&mut zenoh_read, &mut outer_write) => {}
    }
    Ok(())
}

/// The bytes of one whole TLS handshake record holding a ClientHello.
async fn read_client_hello(s: &mut TcpStream) -> Result<Vec<u8>, Refusal> {
    let mut header = [0u8; 5];
    read_exact(s, &mut header).await?;
    let len = check_record_header(&header)?;
    let mut record = vec![0u8; 5 + len];
    record[..5].copy_from_slice(&header);
    read_exact(s, &mut record[5..]).await?;
    if record[5] != 1 {
        return Err(Refusal::NotTls);
    }
    Ok(record)
}

async fn read_exact(s: &mut TcpStream, buf: &mut [u8]) -> Result<(), Refusal> {
    match s.read_exact(buf).await {
        Ok(_) => Ok(()),
        Err(_) => Err(Refusal::ClosedEarly),
    }
}

/// The body length a TLS record header announces, if it is a handshake
/// record of TLS 1.0–1.3's framing.
pub fn check_record_header(h: &[u8; 5]) -> Result<usize, Refusal> {
    let len = u16::from_be_bytes([h[3], h[4]]) as usize;
    if h[0] != 0x16 || h[1] != 3 || h[2] > 4 || len == 0 || len > MAX_RECORD {
        return Err(Refusal::NotTls);
    }
    Ok(len)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_tls_handshake_record_passes_the_header_check() {
        assert_eq!(check_record_header(&[0x16, 3, 1, 2, 0]), Ok(512));
        assert_eq!(check_record_header(&[0x16, 3, 3, 0, 200]), Ok(200));
        for bad in [
            *b"GET /",
            [0x17, 3, 3, 0, 10],
            [0x16, 2, 0, 0, 10],
            [0x16, 3, 1, 0, 0],
            [0x16, 3, 1, 0xff, 0xff],
        ] {
            assert_eq!(check_record_header(&bad), Err(Refusal::NotTls), "{bad:?}");
        }
    }

    #[test]
    fn a_front_door_stands_only_on_plain_tls_endpoints() {
        assert_eq!(public_address("tls/0.0.0.0:7447"), Some("0.0.0.0:7447"));
        assert_eq!(public_address("tls/[::]:7447"), Some("[::]:7447"));
        assert_eq!(public_address("tcp/0.0.0.0:7447"), None);
        assert_eq!(public_address("tls/0.0.0.0:7447#iface=eth0"), None);
    }

    /// Real sockets on loopback: what gets through to the listener behind.
    #[test]
    fn strangers_stop_at_the_door_and_a_hello_goes_through() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let log = StrangerLog::new("manager");
            let port = std::net::TcpListener::bind("127.0.0.1:0")
                .unwrap()
                .local_addr()
                .unwrap()
                .port();
            let front = open(&format!("127.0.0.1:{port}"), log.clone())
                .await
                .unwrap();
            let behind = TcpListener::bind(front.inner.strip_prefix("tls/").unwrap())
                .await
                .unwrap();
            let door = format!("127.0.0.1:{port}");
            use tokio::io::AsyncWriteExt;
            // Garbage, and a connection that closes at once.
            let mut g = TcpStream::connect(&door).await.unwrap();
            g.write_all(b"GET / HTTP/1.0\r\n\r\n").await.unwrap();
            drop(TcpStream::connect(&door).await.unwrap());
            // More unfinished hellos than one address may hold, from
            // another address (loopback has them all).
            let mut held = Vec::new();
            for _ in 0..MAX_PENDING_PER_ADDRESS + 4 {
                let socket = tokio::net::TcpSocket::new_v4().unwrap();
                socket.bind("127.0.0.2:0".parse().unwrap()).unwrap();
                let mut s = socket.connect(door.parse().unwrap()).await.unwrap();
                s.write_all(&[0x16, 3, 1, 2, 0, 1]).await.unwrap();
                held.push(s);
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
            // A hello (its record whole) reaches the listener behind, bytes
            // intact, and its answer comes back.
            let hello = [0x16, 3, 1, 0, 4, 1, 0, 0, 0];
            let mut real = TcpStream::connect(&door).await.unwrap();
            real.write_all(&hello).await.unwrap();
            let (mut z, _) = tokio::time::timeout(Duration::from_secs(5), behind.accept())
                .await
                .expect("the hello never reached the listener behind")
                .unwrap();
            let mut got = vec![0u8; hello.len()];
            z.read_exact(&mut got).await.unwrap();
            assert_eq!(got, hello);
            z.write_all(b"answer").await.unwrap();
            let mut answer = [0u8; 6];
            real.read_exact(&mut answer).await.unwrap();
            assert_eq!(&answer, b"answer");
            // Nothing else came through.
            assert!(
                tokio::time::timeout(Duration::from_millis(200), behind.accept())
                    .await
                    .is_err()
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
            let lines = log.due(std::time::Instant::now());
            let said = lines.join("\n");
            // One line an address: the first refusal from each.
            assert_eq!(lines.len(), 2, "{said}");
            assert!(said.contains("from 127.0.0.1:"), "{said}");
            assert!(
                lines.iter().any(|l| l.contains("from 127.0.0.2:")
                    && l.contains("more unfinished handshakes than one address may hold")),
                "{said}"
            );
            // Garbage, one closed at once, and the 4 over the limit.
            assert_eq!(log.total(), 2 + 4, "{said}");
            drop(held);
        });
    }
}
