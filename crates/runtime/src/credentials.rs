//! A run's own control-plane credentials: a private CA made for the run,
//! one certificate for the manager and one shared by its workers, for
//! zenoh's mutual TLS. A peer without them cannot open a session with the
//! manager, so it can neither read nor write anything of the run.
//!
//! ```text
//! <run>/credentials/            0700
//!   manager/{ca.pem, manager.pem, manager.key}   0600 each
//!   worker/{ca.pem, worker.pem, worker.key}      copy this folder to worker hosts
//! ```
//!
//! The CA's private key is never written: the run needs no third
//! certificate, and a key that does not exist cannot leak.

use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};

/// The folder of a run's credentials, under its run folder.
pub const FOLDER: &str = "credentials";
/// Common name of the manager's certificate (the workers' access control
/// subject is the other one).
pub const MANAGER_NAME: &str = "pedigree-manager";
/// Common name of the workers' certificate, the subject the manager's
/// access control admits.
pub const WORKER_NAME: &str = "pedigree-worker";

/// Which end of the control plane a credential is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Listens, answers, keeps the store.
    Manager,
    /// Dials the manager, claims and reports.
    Worker,
}

impl Role {
    fn stem(self) -> &'static str {
        match self {
            Role::Manager => "manager",
            Role::Worker => "worker",
        }
    }
}

/// One role's credential files.
#[derive(Debug, Clone, PartialEq)]
pub struct Credentials {
    /// The role they are for.
    pub role: Role,
    /// The run CA's certificate (PEM): the only issuer either end trusts.
    pub ca: PathBuf,
    /// This end's certificate (PEM).
    pub cert: PathBuf,
    /// This end's private key (PEM, mode 0600).
    pub key: PathBuf,
}

impl Credentials {
    /// The credentials of `role` in `dir` (a `manager/` or `worker/`
    /// folder), each file checked to be there and readable.
    pub fn load(dir: &Path, role: Role) -> Result<Credentials> {
        let c = Credentials {
            role,
            ca: dir.join("ca.pem"),
            cert: dir.join(format!("{}.pem", role.stem())),
            key: dir.join(format!("{}.key", role.stem())),
        };
        for f in [&c.ca, &c.cert, &c.key] {
            std::fs::File::open(f).with_context(|| {
                format!(
                    "{}: the run's {} credential is missing or unreadable",
                    f.display(),
                    role.stem()
                )
            })?;
        }
        let mode = std::fs::metadata(&c.key)?.permissions().mode();
        if mode & 0o077 != 0 {
            bail!(
                "{}: a private key readable by others (mode {:o}); `chmod 600` it",
                c.key.display(),
                mode & 0o777
            );
        }
        Ok(c)
    }
}

/// `<run_dir>/credentials/manager`.
pub fn manager_dir(run_dir: &Path) -> PathBuf {
    run_dir.join(FOLDER).join("manager")
}

/// `<run_dir>/credentials/worker`: what a worker on another host needs.
pub fn worker_dir(run_dir: &Path) -> PathBuf {
    run_dir.join(FOLDER).join("worker")
}

/// Makes the credentials of the run in `run_dir` unless they exist, and
/// returns their folder. The folder appears whole or not at all (made
/// beside it, then renamed), so a crash or a second process making them
/// at the same moment leaves no half set.
pub fn ensure(run_dir: &Path, run: &str) -> Result<PathBuf> {
    let dir = run_dir.join(FOLDER);
    if dir.exists() {
        Credentials::load(&manager_dir(run_dir), Role::Manager)?;
        Credentials::load(&worker_dir(run_dir), Role::Worker)?;
        return Ok(dir);
    }
    std::fs::create_dir_all(run_dir).with_context(|| run_dir.display().to_string())?;
    let tmp = tempfile::Builder::new()
        .prefix(".credentials-")
        .tempdir_in(run_dir)
        .with_context(|| format!("{}: making the run's credentials", run_dir.display()))?;
    write_all(tmp.path(), run)
        .with_context(|| format!("{}: making the run's credentials", dir.display()))?;
    let made = tmp.keep();
    match std::fs::rename(&made, &dir) {
        Ok(()) => {}
        // Another process made them first: theirs are the run's.
        Err(_) if dir.exists() => {
            let _ = std::fs::remove_dir_all(&made);
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&made);
            return Err(anyhow!("{}: {e}", dir.display()));
        }
    }
    Ok(dir)
}

fn write_all(dir: &Path, run: &str) -> Result<()> {
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))?;
    let ca_key = KeyPair::generate()?;
    let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
    ca_params
        .distinguished_name
        .push(DnType::CommonName, format!("pedigree run {run} CA"));
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca_params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca = ca_params.self_signed(&ca_key)?;
    for role in [Role::Manager, Role::Worker] {
        let key = KeyPair::generate()?;
        let (cn, names, usage) = match role {
            // Workers do not check the name they dial (the run CA signs
            // one server certificate only), but other tools may.
            Role::Manager => (
                MANAGER_NAME,
                vec![
                    "localhost".to_string(),
                    "127.0.0.1".into(),
                    "::1".into(),
                    crate::control::host_name(),
                ],
                ExtendedKeyUsagePurpose::ServerAuth,
            ),
            Role::Worker => (
                WORKER_NAME,
                vec![WORKER_NAME.to_string()],
                ExtendedKeyUsagePurpose::ClientAuth,
            ),
        };
        let mut params = CertificateParams::new(names)?;
        params.distinguished_name.push(DnType::CommonName, cn);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![usage];
        let cert = params.signed_by(&key, &ca, &ca_key)?;
        let sub = dir.join(role.stem());
        std::fs::create_dir(&sub)?;
        std::fs::set_permissions(&sub, std::fs::Permissions::from_mode(0o700))?;
        private_file(&sub.join("ca.pem"), &ca.pem())?;
        private_file(&sub.join(format!("{}.pem", role.stem())), &cert.pem())?;
        private_file(
            &sub.join(format!("{}.key", role.stem())),
            &key.serialize_pem(),
        )?;
    }
    Ok(())
}

fn private_file(path: &Path, text: &str) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| path.display().to_string())?;
    f.write_all(text.as_bytes())
        .and_then(|()| f.sync_all())
        .with_context(|| path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn credentials_are_made_once_private_and_whole() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = ensure(tmp.path(), "r").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&dir.join("manager")), 0o700);
        let w = Credentials::load(&worker_dir(tmp.path()), Role::Worker).unwrap();
        let m = Credentials::load(&manager_dir(tmp.path()), Role::Manager).unwrap();
        for f in [&w.ca, &w.cert, &w.key, &m.ca, &m.cert, &m.key] {
            assert_eq!(mode(f), 0o600, "{}", f.display());
        }
        // One CA for both ends; no CA key anywhere.
        assert_eq!(std::fs::read(&w.ca).unwrap(), std::fs::read(&m.ca).unwrap());
        let names: Vec<String> = walk(&dir);
        assert!(names.iter().all(|n| !n.contains("ca.key")), "{names:?}");
        // A second call keeps them.
        let before = std::fs::read(&w.key).unwrap();
        ensure(tmp.path(), "r").unwrap();
        assert_eq!(std::fs::read(&w.key).unwrap(), before);
        // No temporary folder is left beside them.
        let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
        assert_eq!(left.len(), 1);
    }

    #[test]
    fn a_missing_or_open_key_is_named() {
        let tmp = tempfile::tempdir().unwrap();
        ensure(tmp.path(), "r").unwrap();
        let key = worker_dir(tmp.path()).join("worker.key");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = Credentials::load(&worker_dir(tmp.path()), Role::Worker).unwrap_err();
        assert!(format!("{e:#}").contains("worker.key"), "{e:#}");
        std::fs::remove_file(&key).unwrap();
        let e = ensure(tmp.path(), "r").unwrap_err();
        assert!(format!("{e:#}").contains("worker.key"), "{e:#}");
    }

    fn walk(dir: &Path) -> Vec<String> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p.display().to_string());
            }
        }
        out
    }
}
