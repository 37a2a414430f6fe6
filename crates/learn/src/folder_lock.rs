//! One live writer per role of a folder: a training session (`pedigree
//! train`, `pedigree learn`) holds `<run>/learner.lock`, `pedigree manager`
//! `<run>/manager.lock` and `pedigree evolve|sweep` `<run>/evolve.lock`,
//! each an advisory `flock`. The kernel drops the lock when its process
//! ends, however it ends (SIGKILL included), so a stale file never blocks a
//! resume, and a second live writer is refused before it touches what the
//! first one writes.

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::error::LearnError;

/// A held lock on a folder's role; released when dropped.
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    path: PathBuf,
}

impl FolderLock {
    /// Takes `<dir>/<role>.lock`, waiting up to `wait` for a holder that is
    /// going away (a killed evolve's manager still stopping). Refuses, naming
    /// the holder's pid and the file, when the lock is still held by then.
    pub fn acquire(dir: &Path, role: &str, wait: Duration) -> Result<FolderLock, LearnError> {
        let path = dir.join(format!("{role}.lock"));
        let mut file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| LearnError::io(&path, e))?;
        let deadline = Instant::now() + wait;
        let mut said = false;
        loop {
            // SAFETY: flock on a descriptor we own.
            if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
                break;
            }
            let err = std::io::Error::last_os_error();
            match err.raw_os_error() {
                Some(libc::EWOULDBLOCK) => {}
                // A filesystem without locks must not stop the work: go on
                // unguarded, and say so.
                Some(libc::ENOLCK | libc::EINVAL | libc::EOPNOTSUPP) => {
                    eprintln!(
                        "warning: cannot lock {} ({err}): going on without the check for a second live {role}",
                        path.display()
                    );
                    return Ok(FolderLock { _file: file, path });
                }
                _ => return Err(LearnError::io(&path, err)),
            }
            let holder = holder_of(&mut file);
            if Instant::now() >= deadline {
                return Err(LearnError::Locked {
                    dir: dir.to_path_buf(),
                    role: role.to_string(),
                    holder,
                    lock: path,
                });
            }
            if !said {
                eprintln!(
                    "waiting up to {:.0} s for the run's previous {role} ({holder}) to stop",
                    wait.as_secs_f64()
                );
                said = true;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        // Ours now: say who holds it, for the next one refused.
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .map_err(|e| LearnError::io(&path, e))?;
        Ok(FolderLock { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// `pid N` from the file the holder wrote, or a plain description.
fn holder_of(file: &mut File) -> String {
    let mut text = String::new();
    let _ = file.rewind().and_then(|()| file.read_to_string(&mut text));
    match text.trim().parse::<u32>() {
        Ok(pid) => format!("pid {pid}"),
        Err(_) => "a process that has not written its pid yet".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_with_the_first_ones_pid_until_it_lets_go() {
        let dir = tempfile::tempdir().unwrap();
        let first = FolderLock::acquire(dir.path(), "manager", Duration::ZERO).unwrap();
        // flock belongs to the open file, so a second open in this process
        // contends exactly as another process would.
        let err = FolderLock::acquire(dir.path(), "manager", Duration::from_millis(300))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        assert!(err.contains("manager.lock"), "{err}");
        // Another role is another lock.
        let _evolve = FolderLock::acquire(dir.path(), "evolve", Duration::ZERO).unwrap();
        drop(first);
        let again = FolderLock::acquire(dir.path(), "manager", Duration::ZERO).unwrap();
        assert_eq!(
            std::fs::read_to_string(again.path()).unwrap().trim(),
            std::process::id().to_string()
        );
    }

    #[test]
    fn a_holder_that_goes_away_within_the_wait_is_waited_for() {
        let dir = tempfile::tempdir().unwrap();
        let first = FolderLock::acquire(dir.path(), "manager", Duration::ZERO).unwrap();
        let release = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(300));
            drop(first);
        });
        FolderLock::acquire(dir.path(), "manager", Duration::from_secs(30)).unwrap();
        release.join().unwrap();
    }
}
