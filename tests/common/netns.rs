//! Hosts of a test's own on this machine: Linux network namespaces (from
//! iproute2), one for the manager and one per worker, each worker joined to
//! the manager by a veth pair with its own addresses (`10.77.<i+1>.1` on
//! the manager's side, `.2` on the worker's). Links can be impaired (`tc
//! netem`, or `tc tbf` and nftables where the kernel lacks netem) and cut. Everything is removed when the value is dropped.

use std::path::Path;
use std::process::{Command, Stdio};

/// A manager host and `workers` worker hosts.
pub struct Hosts {
    /// The manager's namespace.
    pub manager: String,
    /// The workers' namespaces.
    pub workers: Vec<String>,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().unwrap_or_else(|e| {
        panic!("ip (iproute2) could not run: {e}; the cluster tests need it (./launch/setup --tests installs it as root)")
    });
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn tc(ns: &str, args: &[&str]) {
    let out = Command::new("ip")
        .args(["netns", "exec", ns, "tc"])
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "tc {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Hosts {
    /// Makes the namespaces (named after `tag` and this process, so tests
    /// running at once do not meet) and their links.
    pub fn new(tag: &str, workers: usize) -> Hosts {
        let base = format!("pg{}{tag}", std::process::id());
        let hosts = Hosts {
            manager: format!("{base}-m"),
            workers: (0..workers).map(|i| format!("{base}-w{i}")).collect(),
        };
        for ns in std::iter::once(&hosts.manager).chain(&hosts.workers) {
            ip(&["netns", "add", ns]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        for (i, w) in hosts.workers.iter().enumerate() {
            let (m_end, w_end) = (format!("to-w{i}"), "to-m".to_string());
            ip(&[
                "link",
                "add",
                &m_end,
                "netns",
                &hosts.manager,
                "type",
                "veth",
                "peer",
                "name",
                &w_end,
                "netns",
                w,
            ]);
            ip(&[
                "-n",
                &hosts.manager,
                "addr",
                "add",
                &format!("10.77.{}.1/24", i + 1),
                "dev",
                &m_end,
            ]);
            ip(&[
                "-n",
                w,
                "addr",
                "add",
                &format!("10.77.{}.2/24", i + 1),
                "dev",
                &w_end,
            ]);
            ip(&["-n", &hosts.manager, "link", "set", &m_end, "up"]);
            ip(&["-n", w, "link", "set", &w_end, "up"]);
        }
        hosts
    }

    /// The manager's address as worker `i` reaches it.
    pub fn manager_address(&self, i: usize) -> String {
        format!("10.77.{}.1", i + 1)
    }

    /// Worker `i`'s own address.
    pub fn worker_address(&self, i: usize) -> String {
        format!("10.77.{}.2", i + 1)
    }

    /// `program` run inside namespace `ns`, stdin closed.
    pub fn command(&self, ns: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns])
            .arg(program)
            .stdin(Stdio::null());
        c
    }

    /// Impairs worker `i`'s link both ways: `tc netem` delay (with a
    /// quarter of it as jitter) and random loss where the kernel has
    /// sch_netem; where it has not, a 20 Mbit/s `tc tbf` and random loss
    /// by nftables (no added delay: nothing else here delays packets).
    /// Returns what was applied, for the test's output.
    pub fn impair(&self, i: usize, delay_ms: u32, loss_percent: f64) -> String {
        let m_end = format!("to-w{i}");
        let ends = [(&self.manager, m_end.as_str()), (&self.workers[i], "to-m")];
        let netem = format!("delay {delay_ms}ms {}ms loss {loss_percent}%", delay_ms / 4);
        let with_netem = ends.iter().all(|(ns, dev)| {
            Command::new("ip")
                .args([
                    "netns", "exec", ns, "tc", "qdisc", "replace", "dev", dev, "root", "netem",
                ])
                .args(netem.split_whitespace())
                .output()
                .is_ok_and(|o| o.status.success())
        });
        if with_netem {
            return format!("tc netem {netem}");
        }
        let threshold = (loss_percent / 100.0 * 4_294_967_296.0) as u64;
        for (ns, dev) in ends {
            tc(
                ns,
                &[
                    "qdisc", "replace", "dev", dev, "root", "tbf", "rate", "20mbit", "burst",
                    "32kbit", "latency", "100ms",
                ],
            );
            let rules = format!(
                "table inet impair {{\n chain input {{\n  type filter hook input priority 0;\n  iifname \"{dev}\" meta random < {threshold} drop\n }}\n}}\n"
            );
            let out = Command::new("ip")
                .args(["netns", "exec", ns, "nft", "-f", "-"])
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .and_then(|mut c| {
                    use std::io::Write;
                    c.stdin.take().unwrap().write_all(rules.as_bytes())?;
                    c.wait_with_output()
                })
                .unwrap_or_else(|e| {
                    panic!("nft (nftables) could not run: {e}; ./launch/setup --tests installs it as root")
                });
            assert!(
                out.status.success(),
                "nft: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        format!(
            "tc tbf 20 Mbit/s and nftables random loss {loss_percent}% (this kernel has no sch_netem, so no added delay)"
        )
    }

    /// Takes worker `i`'s link down (`up = false`) or back up.
    pub fn set_link(&self, i: usize, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&[
            "-n",
            &self.manager,
            "link",
            "set",
            &format!("to-w{i}"),
            state,
        ]);
        ip(&["-n", &self.workers[i], "link", "set", "to-m", state]);
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        // Deleting a namespace deletes its veth ends (and their peers).
        for ns in std::iter::once(&self.manager).chain(&self.workers) {
            let _ = Command::new("ip").args(["netns", "del", ns]).output();
        }
    }
}
