//! The folder where the simulator keeps what is slow to work out and the
//! same every time (the solver's `"auto"` choice, mesh decompositions), so
//! the next process reads it instead: `$PEDIGREE_CACHE_DIR`, else
//! `$XDG_CACHE_HOME/pedigree`, else `~/.cache/pedigree`. A cache that
//! cannot be read or written is passed over: it only saves time.

use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};

/// Where things are kept between processes, if anywhere.
pub fn dir() -> Option<PathBuf> {
    let var = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty());
    var("PEDIGREE_CACHE_DIR")
        .map(PathBuf::from)
        .or_else(|| var("XDG_CACHE_HOME").map(|d| PathBuf::from(d).join("pedigree")))
        .or_else(|| var("HOME").map(|d| PathBuf::from(d).join(".cache").join("pedigree")))
}

/// Hashes `path`'s name, size and modification time into `h`, if it is
/// there.
pub fn stamp(path: &Path, h: &mut impl Hasher) {
    if let Ok(m) = std::fs::metadata(path) {
        path.hash(h);
        m.len().hash(h);
        m.modified().ok().hash(h);
    }
}

/// Hashes this binary's [`stamp`] into `h`: a rebuilt physics works things
/// out again.
pub fn stamp_binary(h: &mut impl Hasher) {
    if let Ok(exe) = std::env::current_exe() {
        stamp(&exe, h);
    }
}

/// Writes `bytes` to `file` through a temporary file and a rename, so a
/// reader never sees half of it; whether it was kept.
pub fn write_atomically(file: &Path, bytes: &[u8]) -> bool {
    let tmp = file.with_extension(format!("tmp{}", std::process::id()));
    let kept = file
        .parent()
        .is_some_and(|d| std::fs::create_dir_all(d).is_ok())
        && std::fs::write(&tmp, bytes).is_ok()
        && std::fs::rename(&tmp, file).is_ok();
    if !kept {
        let _ = std::fs::remove_file(&tmp);
    }
    kept
}
