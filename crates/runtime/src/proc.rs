//! Child processes of the manager side (workers' launchers and evals,
//! `evolve`'s manager and workers): logs appended to a file, their own
//! process group (a terminal's Ctrl-C reaches the parent, which stops them
//! in order), and a death signal should the parent die first.

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};

use anyhow::{Context, Result};

/// Spawns `cmd` with stdout and stderr appended to `log`, in its own
/// process group, getting `death_signal` if this process dies.
pub fn spawn_logged(cmd: &mut Command, log: &Path, death_signal: i32) -> Result<Child> {
    let f = std::fs::File::options()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| log.display().to_string())?;
    cmd.stdin(Stdio::null()).stdout(f.try_clone()?).stderr(f);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            libc::setpgid(0, 0);
            if libc::prctl(libc::PR_SET_PDEATHSIG, death_signal) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.spawn().with_context(|| format!("spawning {cmd:?}"))
}

/// Asks a child to stop (SIGTERM).
pub fn terminate(child: &Child) {
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
}
