//! How often the learner and the experts write about messages they drop. A
//! sender that keeps sending what they cannot read (a sim or an expert of
//! another build, a damaged one) would otherwise cost a line per message,
//! hundreds a second, in their logs (the learner's also goes to the run's
//! membership log).

use std::collections::HashMap;
use std::time::{Duration, Instant};

/// At most one line per sender every this long.
pub(crate) const EVERY: Duration = Duration::from_secs(10);

/// Senders remembered at once: past this the memory starts over (a flood of
/// made-up senders then costs lines, not memory).
const MAX_SENDERS: usize = 1024;

/// Per sender, when its last line was written and how many drops have not
/// been written since.
#[derive(Default)]
pub(crate) struct DropLog {
    senders: HashMap<String, (Instant, u64)>,
}

impl DropLog {
    /// A message of `sender` was dropped at `now`: `Some(n)` when a line is
    /// due, `n` being the drops of `sender` not written since its last line;
    /// `None` when this one is only counted.
    pub(crate) fn note(&mut self, sender: &str, now: Instant) -> Option<u64> {
        if let Some((last, unwritten)) = self.senders.get_mut(sender) {
            if now.duration_since(*last) < EVERY {
                *unwritten += 1;
                return None;
            }
            let n = *unwritten;
            *last = now;
            *unwritten = 0;
            return Some(n);
        }
        if self.senders.len() >= MAX_SENDERS {
            self.senders.clear();
        }
        self.senders.insert(sender.to_string(), (now, 0));
        Some(0)
    }
}

/// The tail a line gets for the drops it stands for.
pub(crate) fn unwritten(n: u64) -> String {
    match n {
        0 => String::new(),
        n => format!(" ({n} more dropped since the last such line)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flood_from_one_sender_writes_one_line_every_ten_seconds_with_the_count() {
        let mut log = DropLog::default();
        let t0 = Instant::now();
        assert_eq!(
            log.note("sim 1 (pid 7)", t0),
            Some(0),
            "the first is written"
        );
        for i in 1..100 {
            let at = t0 + Duration::from_millis(i * 50);
            assert_eq!(log.note("sim 1 (pid 7)", at), None);
        }
        // Another sender is not held back by the first one's flood.
        assert_eq!(log.note("expert 2", t0 + Duration::from_secs(1)), Some(0));
        assert_eq!(log.note("sim 1 (pid 7)", t0 + EVERY), Some(99));
        assert_eq!(log.note("sim 1 (pid 7)", t0 + EVERY), None);
        assert_eq!(unwritten(0), "");
        assert_eq!(unwritten(99), " (99 more dropped since the last such line)");
    }

    #[test]
    fn made_up_senders_do_not_grow_the_memory_without_end() {
        let mut log = DropLog::default();
        let t0 = Instant::now();
        for i in 0..5 * MAX_SENDERS {
            assert_eq!(log.note(&format!("sim {i}"), t0), Some(0));
            assert!(log.senders.len() <= MAX_SENDERS);
        }
    }
}
