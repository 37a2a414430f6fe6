//! pedigree's Prometheus endpoint. A long-lived process given
//! `--metrics-addr` (sim actor, expert, learner, launcher, worker, manager)
//! installs `metrics-exporter-prometheus`'s recorder and serves its text at
//! `http://ADDR/metrics`; the code that measures only calls the `metrics`
//! macros, which cost next to nothing where no endpoint is served.
//!
//! | module | holds |
//! | --- | --- |
//! | this one | the endpoint: the first free port of a range, HTTP, the file_sd target file |
//! | [`process`] | this process's CPU time and resident memory, from `/proc` |
//!
//! The exporter's own HTTP listener takes one fixed address and does not
//! say which port it bound, so a range shared by a process graph could not
//! be served by it without a race between two processes trying the same
//! port: this crate binds the port itself and answers with `tiny_http`.

pub mod process;

use std::fmt::Write as _;
use std::net::{IpAddr, SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;

use anyhow::{anyhow, bail, Context, Result};
use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use pedigree_proto::commands::MetricsArgs;
use pedigree_proto::MetricsAddr;

use crate::process::ProcUnits;

/// The content type of Prometheus's text exposition format.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// Who serves: the labels every series of the process carries, and the
/// name of its target file.
#[derive(Debug, Clone)]
pub struct Identity {
    /// `sim`, `expert`, `learner`, `launcher`, `worker` or `manager`
    /// (the label `pedigree_role`).
    pub role: &'static str,
    /// The process's id within its role (`pedigree_id`): an actor id, a
    /// worker id, the run's name for its manager.
    pub id: String,
    /// What it belongs to: `("pedigree_job", job)` for a job's processes,
    /// `("pedigree_run", run)` for a run's manager and workers.
    pub scope: (&'static str, String),
}

impl Identity {
    fn labels(&self) -> [(&'static str, &str); 3] {
        [
            ("pedigree_role", self.role),
            ("pedigree_id", &self.id),
            (self.scope.0, &self.scope.1),
        ]
    }
}

/// A served `/metrics`: alive while this value is, its target file removed
/// when it is dropped.
pub struct Endpoint {
    addr: SocketAddr,
    server: Arc<tiny_http::Server>,
    thread: Option<JoinHandle<()>>,
    target_file: Option<PathBuf>,
}

impl Endpoint {
    /// Serves this process's metrics as `args` asks (nothing when it gives
    /// no address): binds the first free port of the range, installs the
    /// global `metrics` recorder with `who`'s labels, and writes the target
    /// file when `args` names a folder for them. Fails when no port of the
    /// range is free, or a recorder is already installed.
    pub fn serve(args: &MetricsArgs, who: &Identity) -> Result<Option<Endpoint>> {
        let Some(spec) = args.metrics_addr else {
            if args.metrics_targets.is_some() {
                bail!("--metrics-targets needs --metrics-addr: an address to serve");
            }
            return Ok(None);
        };
        let listener = bind_first_free(&spec)?;
        let addr = listener
            .local_addr()
            .context("the metrics listener's address")?;
        let mut builder = PrometheusBuilder::new();
        for (k, v) in who.labels() {
            builder = builder.add_global_label(k, v);
        }
        let recorder = builder.build_recorder();
        let handle = recorder.handle();
        metrics::set_global_recorder(recorder)
            .map_err(|_| anyhow!("a metrics recorder is already installed in this process"))?;
        let server = Arc::new(
            tiny_http::Server::from_listener(listener, None)
                .map_err(|e| anyhow!("serving metrics at {addr}: {e}"))?,
        );
        let process_labels = label_text(&who.labels());
        let thread = {
            let server = server.clone();
            std::thread::Builder::new()
                .name("metrics-http".into())
                .spawn(move || answer(&server, &handle, &process_labels))
                .context("starting the metrics thread")?
        };
        let target_file = match &args.metrics_targets {
            Some(dir) => Some(write_target_file(dir, who, addr)?),
            None => None,
        };
        Ok(Some(Endpoint {
            addr,
            server,
            thread: Some(thread),
            target_file,
        }))
    }

    /// [`Endpoint::serve`] for a process started by another (a graph's
    /// actors and learner): one that cannot serve says why on stderr and
    /// goes on without, since its work matters more than its metrics.
    pub fn serve_or_warn(args: &MetricsArgs, who: &Identity) -> Option<Endpoint> {
        match Endpoint::serve(args, who) {
            Ok(e) => e,
            Err(e) => {
                eprintln!("{} {}: serves no metrics: {e:#}", who.role, who.id);
                None
            }
        }
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The file_sd target file it wrote, if any.
    pub fn target_file(&self) -> Option<&Path> {
        self.target_file.as_deref()
    }
}

impl Drop for Endpoint {
    fn drop(&mut self) {
        if let Some(f) = &self.target_file {
            let _ = std::fs::remove_file(f);
        }
        self.server.unblock();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Removes the target files in `dir` that processes of this host wrote and
/// that are no longer alive: what a supervisor does after a child (and
/// whatever the child started) was killed before it could remove its own.
/// Files of other hosts (a folder shared between hosts) are left alone.
pub fn prune_dead_targets(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let host = hostname();
    for e in entries.flatten() {
        let path = e.path();
        if path.extension().is_none_or(|x| x != "json") {
            continue;
        }
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else {
            continue;
        };
        let labels = &v[0]["labels"];
        let ours = labels[HOST_LABEL].as_str() == host.as_deref();
        let pid = labels[PID_LABEL]
            .as_str()
            .and_then(|p| p.parse::<i32>().ok());
        if let (true, Some(pid)) = (ours, pid) {
            if !alive(pid) {
                let _ = std::fs::remove_file(&path);
            }
        }
    }
}

/// Whether a process `pid` exists.
fn alive(pid: i32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

/// The target file's labels that say who wrote it; Prometheus drops
/// labels starting with `__` after relabelling, so they reach no series.
const HOST_LABEL: &str = "__meta_pedigree_host";
const PID_LABEL: &str = "__meta_pedigree_pid";

/// The first port of `spec` that binds.
fn bind_first_free(spec: &MetricsAddr) -> Result<TcpListener> {
    let mut in_use = 0;
    for addr in spec.candidates() {
        match TcpListener::bind(addr) {
            Ok(l) => return Ok(l),
            Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => in_use += 1,
            Err(e) => bail!("metrics address {addr}: {e}"),
        }
    }
    if spec.is_single() {
        bail!("metrics address {spec}: the port is in use")
    }
    bail!(
        "metrics address {spec}: all {in_use} ports are in use; give a range with a port for every process"
    )
}

/// Answers requests until the server is unblocked.
fn answer(server: &tiny_http::Server, handle: &PrometheusHandle, process_labels: &str) {
    let units = ProcUnits::new();
    for request in server.incoming_requests() {
        let path = request.url().split('?').next().unwrap_or("");
        let get = matches!(
            request.method(),
            tiny_http::Method::Get | tiny_http::Method::Head
        );
        let response = match (get, path) {
            (true, "/metrics") => {
                handle.run_upkeep();
                let mut text = handle.render();
                process_metrics(&mut text, &units, process_labels);
                tiny_http::Response::from_string(text).with_header(header(CONTENT_TYPE))
            }
            (true, "/") => tiny_http::Response::from_string(
                "pedigree: this process's metrics are at /metrics\n",
            )
            .with_header(header("text/plain; charset=utf-8")),
            (true, _) => {
                tiny_http::Response::from_string("not found: try /metrics\n").with_status_code(404)
            }
            (false, _) => {
                tiny_http::Response::from_string("only GET is served\n").with_status_code(405)
            }
        };
        // A scraper that hung up is its own affair.
        let _ = request.respond(response);
    }
}

fn header(content_type: &str) -> tiny_http::Header {
    tiny_http::Header::from_bytes(&b"Content-Type"[..], content_type.as_bytes())
        .expect("a valid header")
}

/// `{k="v",…}` with Prometheus's escapes.
fn label_text(labels: &[(&str, &str)]) -> String {
    let mut s = String::from("{");
    for (i, (k, v)) in labels.iter().enumerate() {
        if i > 0 {
            s.push(',');
        }
        let v = v
            .replace('\\', "\\\\")
            .replace('"', "\\\"")
            .replace('\n', "\\n");
        let _ = write!(s, "{k}=\"{v}\"");
    }
    s.push('}');
    s
}

/// Appends the `process_*` metrics Prometheus's own clients export, read
/// at the moment of the scrape.
fn process_metrics(text: &mut String, units: &ProcUnits, labels: &str) {
    if let Some(cpu) = units.cpu_seconds() {
        let _ = write!(
            text,
            "# HELP process_cpu_seconds_total Total user and system CPU time spent in seconds.\n\
             # TYPE process_cpu_seconds_total counter\n\
             process_cpu_seconds_total{labels} {cpu}\n"
        );
    }
    if let Some(rss) = units.resident_bytes() {
        let _ = write!(
            text,
            "# HELP process_resident_memory_bytes Resident memory size in bytes.\n\
             # TYPE process_resident_memory_bytes gauge\n\
             process_resident_memory_bytes{labels} {rss}\n"
        );
    }
}

/// Writes `<dir>/<role>-<id>-<pid>.json`, a Prometheus file_sd target list
/// naming `addr` (the host's name where it listens on every interface),
/// whole or not at all.
fn write_target_file(dir: &Path, who: &Identity, addr: SocketAddr) -> Result<PathBuf> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("metrics targets folder {}", dir.display()))?;
    let host = if addr.ip().is_unspecified() {
        hostname().unwrap_or_else(|| "localhost".into())
    } else {
        match addr.ip() {
            IpAddr::V4(ip) => ip.to_string(),
            IpAddr::V6(ip) => format!("[{ip}]"),
        }
    };
    let body = serde_json::json!([{
        "targets": [format!("{host}:{}", addr.port())],
        "labels": {
            HOST_LABEL: hostname(),
            PID_LABEL: std::process::id().to_string(),
        },
    }]);
    let stem = format!("{}-{}-{}", who.role, who.id, std::process::id());
    let path = dir.join(format!("{stem}.json"));
    let tmp = dir.join(format!(".{stem}.json.tmp"));
    std::fs::write(&tmp, format!("{body:#}\n"))
        .and_then(|_| std::fs::rename(&tmp, &path))
        .with_context(|| format!("metrics target file {}", path.display()))?;
    Ok(path)
}

fn hostname() -> Option<String> {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if rc != 0 {
        return None;
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8(buf[..end].to_vec()).ok()
}

#[cfg(test)]
mod tests {
    use std::io::{Read, Write};
    use std::net::TcpStream;

    use super::*;

    fn get(addr: SocketAddr, path: &str) -> String {
        let mut s = TcpStream::connect(addr).unwrap();
        write!(s, "GET {path} HTTP/1.0\r\nHost: x\r\n\r\n").unwrap();
        let mut out = String::new();
        s.read_to_string(&mut out).unwrap();
        out
    }

    fn args(addr: &str, targets: Option<&Path>) -> MetricsArgs {
        MetricsArgs {
            metrics_addr: Some(addr.parse().unwrap()),
            metrics_targets: targets.map(Path::to_path_buf),
        }
    }

    // One test installs the process's one global recorder.
    #[test]
    fn an_endpoint_serves_what_the_macros_record_on_the_first_free_port_and_names_itself() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("targets");
        let taken = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = taken.local_addr().unwrap().port();
        // A range whose first port is taken: the endpoint takes the next free one.
        let range = format!("127.0.0.1:{port}-{}", port.saturating_add(40));
        let who = Identity {
            role: "sim",
            id: "3".into(),
            scope: ("pedigree_job", "j\"1".into()),
        };
        let e = Endpoint::serve(&args(&range, Some(&dir)), &who)
            .unwrap()
            .unwrap();
        assert_ne!(e.addr().port(), port);
        metrics::gauge!("pedigree_test_envs").set(16.0);
        metrics::counter!("pedigree_test_resets_total").absolute(7);
        let reply = get(e.addr(), "/metrics");
        assert!(
            reply.starts_with("HTTP/1.1 200") || reply.starts_with("HTTP/1.0 200"),
            "{reply}"
        );
        assert!(reply.contains(CONTENT_TYPE), "{reply}");
        let want =
            r#"pedigree_test_envs{pedigree_role="sim",pedigree_id="3",pedigree_job="j\"1"} 16"#;
        assert!(reply.contains(want), "{reply}");
        assert!(
            reply.contains("# TYPE pedigree_test_resets_total counter"),
            "{reply}"
        );
        assert!(
            reply.contains("process_cpu_seconds_total{pedigree_role=\"sim\""),
            "{reply}"
        );
        assert!(reply.contains("process_resident_memory_bytes{"), "{reply}");
        assert!(get(e.addr(), "/nothing").contains(" 404 "));
        // The target file names the endpoint; it goes with it.
        let file = e.target_file().unwrap().to_path_buf();
        let t: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
        assert_eq!(t[0]["targets"][0], format!("127.0.0.1:{}", e.addr().port()));
        assert_eq!(t[0]["labels"][PID_LABEL], std::process::id().to_string());
        // A second recorder in one process is refused, naming why.
        let err = Endpoint::serve(&args("127.0.0.1:0", None), &who)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("already installed"), "{err}");
        drop(e);
        assert!(!file.exists());
        // What a supervisor removes after a child was killed before it
        // could: files of this host's dead processes, not the living's nor
        // other hosts'.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let file = |name: &str, host: Option<String>, pid: u32| {
            let body = serde_json::json!([{"targets": ["x:1"], "labels": {HOST_LABEL: host, PID_LABEL: pid.to_string()}}]);
            std::fs::write(dir.join(name), body.to_string()).unwrap();
        };
        file("sim-1-dead.json", hostname(), dead);
        file("sim-2-alive.json", hostname(), std::process::id());
        file("sim-3-elsewhere.json", Some("another-host".into()), dead);
        prune_dead_targets(&dir);
        assert!(!dir.join("sim-1-dead.json").exists());
        assert!(dir.join("sim-2-alive.json").exists());
        assert!(dir.join("sim-3-elsewhere.json").exists());
    }

    #[test]
    fn a_range_with_no_free_port_is_refused_saying_so() {
        let a = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = a.local_addr().unwrap().port();
        let e = bind_first_free(&format!("127.0.0.1:{port}").parse().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("in use"), "{e}");
        let e = bind_first_free(&"192.0.2.1:9100".parse().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("192.0.2.1:9100"), "{e}");
    }

    #[test]
    fn nothing_is_served_without_an_address_and_targets_alone_are_refused() {
        let who = Identity {
            role: "worker",
            id: "w0".into(),
            scope: ("pedigree_run", "r".into()),
        };
        assert!(Endpoint::serve(&MetricsArgs::default(), &who)
            .unwrap()
            .is_none());
        let targets_alone = MetricsArgs {
            metrics_addr: None,
            metrics_targets: Some("t".into()),
        };
        let e = Endpoint::serve(&targets_alone, &who)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("needs --metrics-addr"), "{e}");
    }
}
