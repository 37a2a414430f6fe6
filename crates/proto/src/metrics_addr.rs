//! Where a process serves its metrics for Prometheus to scrape
//! (`--metrics-addr`, `[graph] metrics_addr`, `[metrics] addr`): one
//! address, or a range of ports that a whole process graph shares, each
//! process taking the first port of it that is free.

use std::fmt;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::str::FromStr;

/// `HOST:PORT` or `HOST:FIRST-LAST`. `HOST` is an IP address (`[::1]` for
/// IPv6) or `localhost`; port 0 asks the system for any free port. It reads
/// and writes as that string (TOML, argv).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct MetricsAddr {
    /// The address to bind.
    pub host: IpAddr,
    /// The first port to try.
    pub first: u16,
    /// The last port to try (`first` for a single port).
    pub last: u16,
}

/// Why a string is not a [`MetricsAddr`]; its message states the form.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("metrics address {given:?} {why}; expected HOST:PORT or HOST:FIRST-LAST, e.g. 127.0.0.1:9100-9131")]
pub struct MetricsAddrError {
    /// The text given (cut at 100 characters for the message).
    pub given: String,
    /// What is wrong with it.
    pub why: String,
}

impl MetricsAddr {
    /// The ports to try, in order.
    pub fn ports(&self) -> impl Iterator<Item = u16> {
        self.first..=self.last
    }

    /// The addresses to try, in order.
    pub fn candidates(&self) -> impl Iterator<Item = SocketAddr> + '_ {
        self.ports().map(|p| SocketAddr::new(self.host, p))
    }

    /// Whether it names a single port (or any free one, port 0).
    pub fn is_single(&self) -> bool {
        self.first == self.last
    }
}

impl FromStr for MetricsAddr {
    type Err = MetricsAddrError;

    fn from_str(text: &str) -> Result<MetricsAddr, MetricsAddrError> {
        let refuse = |why: &str| MetricsAddrError {
            given: text.chars().take(100).collect(),
            why: why.to_string(),
        };
        let (host, ports) = text.rsplit_once(':').ok_or_else(|| refuse("has no port"))?;
        let host: IpAddr = match host {
            "localhost" => IpAddr::V4(Ipv4Addr::LOCALHOST),
            h => h
                .strip_prefix('[')
                .and_then(|h| h.strip_suffix(']'))
                .unwrap_or(h)
                .parse()
                .map_err(|_| refuse("has a host that is not an IP address or localhost"))?,
        };
        let port = |p: &str| {
            p.parse::<u16>()
                .map_err(|_| refuse("has a port that is not a number from 0 to 65535"))
        };
        let (first, last) = match ports.split_once('-') {
            Some((a, b)) => (port(a)?, port(b)?),
            None => {
                let p = port(ports)?;
                (p, p)
            }
        };
        if first > last {
            return Err(refuse("has a range whose first port is above its last"));
        }
        if first == 0 && last != 0 {
            return Err(refuse(
                "has a range starting at port 0 (give 0 alone for any free port)",
            ));
        }
        Ok(MetricsAddr { host, first, last })
    }
}

impl TryFrom<String> for MetricsAddr {
    type Error = MetricsAddrError;
    fn try_from(s: String) -> Result<MetricsAddr, MetricsAddrError> {
        s.parse()
    }
}

impl From<MetricsAddr> for String {
    fn from(a: MetricsAddr) -> String {
        a.to_string()
    }
}

impl fmt::Display for MetricsAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.host {
            IpAddr::V4(h) => write!(f, "{h}")?,
            IpAddr::V6(h) => write!(f, "[{h}]")?,
        }
        if self.is_single() {
            write!(f, ":{}", self.first)
        } else {
            write!(f, ":{}-{}", self.first, self.last)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_ports_ranges_and_hosts_read_and_write_back() {
        for (text, first, last) in [
            ("127.0.0.1:9100", 9100, 9100),
            ("0.0.0.0:9100-9131", 9100, 9131),
            ("[::1]:0", 0, 0),
        ] {
            let a: MetricsAddr = text.parse().unwrap();
            assert_eq!((a.first, a.last), (first, last), "{text}");
            assert_eq!(a.to_string(), text);
        }
        let a: MetricsAddr = "localhost:9100-9101".parse().unwrap();
        assert_eq!(a.to_string(), "127.0.0.1:9100-9101");
        assert_eq!(a.ports().collect::<Vec<_>>(), vec![9100, 9101]);
    }

    #[test]
    fn bad_addresses_are_refused_naming_what_is_wrong() {
        for (text, why) in [
            ("9100", "has no port"),
            ("example.org:9100", "not an IP address"),
            ("127.0.0.1:http", "not a number"),
            ("127.0.0.1:70000", "not a number"),
            ("127.0.0.1:9200-9100", "above its last"),
            ("127.0.0.1:0-10", "starting at port 0"),
            ("127.0.0.1:9100-", "not a number"),
        ] {
            let e = text.parse::<MetricsAddr>().unwrap_err().to_string();
            assert!(e.contains(why), "{text}: {e}");
            assert!(e.contains("HOST:FIRST-LAST"), "{text}: {e}");
        }
    }

    #[test]
    fn it_reads_from_toml_as_a_string_and_refuses_a_bad_one_there() {
        #[derive(serde::Deserialize)]
        struct T {
            addr: MetricsAddr,
        }
        let t: T = toml::from_str("addr = \"127.0.0.1:9100-9103\"").unwrap();
        assert_eq!(t.addr.last, 9103);
        let e = toml::from_str::<T>("addr = \"127.0.0.1\"")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("has no port"), "{e}");
    }
}
