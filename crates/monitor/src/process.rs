//! This process's CPU time and resident memory, read from `/proc/self`
//! (another's from `/proc/<pid>`, for benchmarks that watch a child):
//! the per-second figures of the metrics records and the `process_*`
//! metrics Prometheus expects of every target.

/// Clock ticks per second and bytes per page, asked of the system once.
#[derive(Debug, Clone, Copy)]
pub struct ProcUnits {
    ticks_per_s: f64,
    page_bytes: f64,
}

impl ProcUnits {
    /// The system's units (the usual 100 ticks and 4 KiB where it will not say).
    pub fn new() -> ProcUnits {
        // SAFETY: sysconf only reads configuration values.
        let (ticks, page) = unsafe {
            (
                libc::sysconf(libc::_SC_CLK_TCK),
                libc::sysconf(libc::_SC_PAGESIZE),
            )
        };
        ProcUnits {
            ticks_per_s: if ticks > 0 { ticks as f64 } else { 100.0 },
            page_bytes: if page > 0 { page as f64 } else { 4096.0 },
        }
    }

    /// User and system CPU time this process has used, seconds.
    pub fn cpu_seconds(&self) -> Option<f64> {
        self.cpu_seconds_at("/proc/self")
    }

    /// User and system CPU time process `pid` has used, seconds (`None`
    /// once it has gone).
    pub fn cpu_seconds_of(&self, pid: u32) -> Option<f64> {
        self.cpu_seconds_at(&format!("/proc/{pid}"))
    }

    /// The most memory process `pid` has held resident, bytes (`VmHWM`).
    pub fn peak_resident_bytes_of(pid: u32) -> Option<f64> {
        let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
        let kb = s.lines().find_map(|l| l.strip_prefix("VmHWM:"))?;
        Some(
            kb.trim()
                .trim_end_matches("kB")
                .trim()
                .parse::<f64>()
                .ok()?
                * 1024.0,
        )
    }

    fn cpu_seconds_at(&self, proc_dir: &str) -> Option<f64> {
        let s = std::fs::read_to_string(format!("{proc_dir}/stat")).ok()?;
        // Fields after the parenthesised name: state is field 3, utime 14, stime 15.
        let rest = s.rsplit_once(')')?.1;
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
        Some(ticks / self.ticks_per_s)
    }

    /// Resident memory, bytes.
    pub fn resident_bytes(&self) -> Option<f64> {
        let s = std::fs::read_to_string("/proc/self/statm").ok()?;
        let pages = s.split_whitespace().nth(1)?.parse::<f64>().ok()?;
        Some(pages * self.page_bytes)
    }
}

impl Default for ProcUnits {
    fn default() -> Self {
        ProcUnits::new()
    }
}

#[cfg(test)]
mod tests {
    use super::ProcUnits;

    #[test]
    fn this_process_has_used_cpu_and_holds_memory() {
        let u = ProcUnits::new();
        let t0 = u.cpu_seconds().unwrap();
        let mut x = 0u64;
        for i in 0..20_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        std::hint::black_box(x);
        assert!(u.cpu_seconds().unwrap() >= t0);
        assert!(u.resident_bytes().unwrap() > 1e6);
        let me = std::process::id();
        assert!(u.cpu_seconds_of(me).unwrap() >= t0);
        assert!(ProcUnits::peak_resident_bytes_of(me).unwrap() >= 1e6);
    }
}
