//! Telling a full disk from other failures. A job that fails because its
//! disk is full is not the job's fault: it goes back to the queue without
//! counting as an attempt, its worker stops, and the person is told which
//! folder to make room in.

use std::ffi::CString;
use std::os::unix::ffi::OsStrExt;
use std::path::Path;

/// Below this many free bytes a folder's disk counts as full (a learner's
/// next checkpoint or the store's next page would not fit).
pub const FULL_BELOW_BYTES: u64 = 1 << 20;

/// Bytes free to an unprivileged writer on the filesystem holding `path`
/// (the nearest existing ancestor), or `None` when it cannot be asked.
pub fn free_bytes(path: &Path) -> Option<u64> {
    let mut p = path;
    while !p.exists() {
        p = p.parent()?;
    }
    let c = CString::new(p.as_os_str().as_bytes()).ok()?;
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a valid NUL-terminated path and `st` a valid out-pointer.
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    (rc == 0).then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

/// Whether an error's text is the operating system's or SQLite's "disk
/// full" (ENOSPC, EDQUOT, SQLITE_FULL).
pub fn says_full(text: &str) -> bool {
    [
        "No space left on device",
        "database or disk is full",
        "Disk quota exceeded",
    ]
    .iter()
    .any(|s| text.contains(s))
}

/// When `text` says the disk is full or the disk holding `dir` nearly is:
/// a sentence naming the folder and what to do.
pub fn full_disk_hint(dir: &Path, text: &str) -> Option<String> {
    let free = free_bytes(dir);
    if !says_full(text) && free.is_none_or(|f| f >= FULL_BELOW_BYTES) {
        return None;
    }
    Some(format!(
        "the disk holding {} is full ({} free): make room there and run the same command again to resume",
        dir.display(),
        free.map_or("unknown".into(), |f| format!("{} KB", f / 1024))
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_is_told_by_its_text_or_its_free_space() {
        let here = std::env::temp_dir();
        assert!(free_bytes(&here).is_some_and(|f| f > 0));
        assert!(free_bytes(&here.join("not/yet/made")).is_some());
        assert!(says_full("write x: No space left on device (os error 28)"));
        assert!(says_full("database or disk is full"));
        assert!(!says_full("permission denied"));
        let hint = full_disk_hint(&here, "No space left on device").unwrap();
        assert!(hint.contains(&here.display().to_string()), "{hint}");
    }
}
