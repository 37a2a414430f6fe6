//! Content-addressed blobs (checkpoint bundles) on disk: `DIR/<sha256>`,
//! written by atomic rename, verified on every read. The same store serves
//! the manager (`runs/<name>/blobs/`) and a worker's cache.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use pedigree_learn::checkpoint::{read_manifest, sha256_hex, write_atomic};
use serde::{Deserialize, Serialize};

/// A folder of blobs named by their sha256.
#[derive(Debug, Clone)]
pub struct BlobStore {
    dir: PathBuf,
}

/// Why a blob could not be read.
#[derive(Debug, thiserror::Error)]
pub enum BlobError {
    /// No such blob.
    #[error("blob {sha} is not in {dir}")]
    Missing {
        /// The blob.
        sha: String,
        /// The store.
        dir: PathBuf,
    },
    /// Its bytes do not hash to its name.
    #[error("blob {path} is corrupt: its bytes hash to {got}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What they hash to.
        got: String,
    },
    /// Reading failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// Whether `s` is a lowercase sha256 hex digest (so it is safe as a file name).
pub fn is_sha256(s: &str) -> bool {
    s.len() == 64
        && s.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

impl BlobStore {
    /// Opens (creating) the folder.
    pub fn open(dir: impl Into<PathBuf>) -> Result<BlobStore> {
        let dir = dir.into();
        std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
        Ok(BlobStore { dir })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Where blob `sha` lives.
    pub fn path(&self, sha: &str) -> PathBuf {
        self.dir.join(sha)
    }

    /// Stores `bytes`, returning their sha256. Storing what is already there
    /// is a no-op (a present but corrupt copy is replaced).
    pub fn put(&self, bytes: &[u8]) -> Result<String> {
        let sha = sha256_hex(bytes);
        if self.get(&sha).is_ok() {
            return Ok(sha);
        }
        write_atomic(&self.path(&sha), bytes)?;
        Ok(sha)
    }

    /// Stores `bytes` that the sender says hash to `sha`, refusing them if
    /// they do not.
    pub fn put_expecting(&self, sha: &str, bytes: &[u8]) -> Result<()> {
        let got = sha256_hex(bytes);
        if got != sha {
            bail!("upload claimed sha256 {sha} but its bytes hash to {got}");
        }
        self.put(bytes)?;
        Ok(())
    }

    /// Reads and verifies blob `sha`.
    pub fn get(&self, sha: &str) -> Result<Vec<u8>, BlobError> {
        if !is_sha256(sha) {
            return Err(BlobError::Missing {
                sha: sha.into(),
                dir: self.dir.clone(),
            });
        }
        let path = self.path(sha);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(BlobError::Missing {
                    sha: sha.into(),
                    dir: self.dir.clone(),
                })
            }
            Err(source) => return Err(BlobError::Io { path, source }),
        };
        let got = sha256_hex(&bytes);
        if got != sha {
            return Err(BlobError::Corrupt { path, got });
        }
        Ok(bytes)
    }

    /// Moves a corrupt blob aside (`<sha>.corrupt`) so a good copy can take
    /// its place; the bad bytes are kept for a post-mortem.
    pub fn quarantine(&self, sha: &str) -> Result<PathBuf> {
        let from = self.path(sha);
        let to = self.dir.join(format!("{sha}.corrupt"));
        std::fs::rename(&from, &to).with_context(|| from.display().to_string())?;
        Ok(to)
    }
}

/// A policy checkpoint as one blob: its manifest (without training state)
/// and its weights file. Optimiser state stays with the job that wrote it.
#[derive(Debug, Serialize, Deserialize)]
struct Bundle {
    manifest_json: String,
    weights_file: String,
    #[serde(with = "crate::wire::bytes_field")]
    weights: Vec<u8>,
}

fn decode_bundle(bytes: &[u8]) -> Result<Bundle> {
    let (bundle, _): (Bundle, usize) =
        bincode::serde::decode_from_slice(bytes, crate::wire::bincode_config())
            .context("not a checkpoint bundle")?;
    Ok(bundle)
}

/// Bundles the checkpoint at `manifest` (a `.json` or a folder holding
/// `latest.json`) into blob bytes.
pub fn pack_checkpoint(manifest: &Path) -> Result<Vec<u8>> {
    let path = if manifest.is_dir() {
        manifest.join("latest.json")
    } else {
        manifest.to_path_buf()
    };
    let m = read_manifest(&path)?;
    let weights_path = path
        .parent()
        .unwrap_or(Path::new("."))
        .join(&m.weights.file);
    let weights =
        std::fs::read(&weights_path).with_context(|| weights_path.display().to_string())?;
    if sha256_hex(&weights) != m.weights.sha256 {
        bail!(
            "{}: weights do not match the manifest's sha256",
            weights_path.display()
        );
    }
    pack_manifest(&m, weights)
}

/// Bundles manifest `m` (its training state left out: a species is its
/// policy) with the weights it names, which the caller has checked.
pub fn pack_manifest(m: &pedigree_learn::Manifest, weights: Vec<u8>) -> Result<Vec<u8>> {
    let mut m = m.clone();
    m.train = None;
    let bundle = Bundle {
        manifest_json: serde_json::to_string_pretty(&m)?,
        weights_file: m.weights.file.clone(),
        weights,
    };
    Ok(bincode::serde::encode_to_vec(
        &bundle,
        crate::wire::bincode_config(),
    )?)
}

/// Checks that `bytes` decode as a checkpoint bundle whose manifest names
/// weights that hash as it says.
pub fn check_bundle(bytes: &[u8]) -> Result<()> {
    let bundle = decode_bundle(bytes)?;
    let m: pedigree_learn::Manifest =
        serde_json::from_str(&bundle.manifest_json).context("bundle manifest")?;
    if sha256_hex(&bundle.weights) != m.weights.sha256 {
        bail!("the bundle's weights do not match its manifest's sha256");
    }
    Ok(())
}

/// Checks that `bytes` are a learner's `metrics.csv`: UTF-8 text whose
/// header starts with `iteration`.
pub fn check_training_log(bytes: &[u8]) -> Result<()> {
    let text = std::str::from_utf8(bytes).context("a training log must be UTF-8 text")?;
    let header = text.lines().next().unwrap_or_default();
    if !header.starts_with("iteration,") {
        bail!("a training log's header starts with `iteration,`; this one is `{header}`");
    }
    Ok(())
}

/// Unpacks blob bytes into `dir` (`policy.json` and its weights file) and
/// returns the manifest's path. Unpacking the same blob again is a no-op.
pub fn unpack_checkpoint(bytes: &[u8], dir: &Path) -> Result<PathBuf> {
    let bundle = decode_bundle(bytes)?;
    if bundle.weights_file.contains('/') || bundle.weights_file.starts_with('.') {
        bail!(
            "checkpoint bundle names weights file `{}`",
            bundle.weights_file
        );
    }
    std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    write_atomic(&dir.join(&bundle.weights_file), &bundle.weights)?;
    let manifest = dir.join("policy.json");
    write_atomic(&manifest, bundle.manifest_json.as_bytes())?;
    read_manifest(&manifest)?;
    Ok(manifest)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blobs_are_verified_on_read() {
        let dir = tempfile::tempdir().unwrap();
        let store = BlobStore::open(dir.path()).unwrap();
        let sha = store.put(b"hello pup").unwrap();
        assert!(is_sha256(&sha));
        assert_eq!(store.get(&sha).unwrap(), b"hello pup");
        // Flip one byte.
        let mut bytes = std::fs::read(store.path(&sha)).unwrap();
        bytes[3] ^= 1;
        std::fs::write(store.path(&sha), bytes).unwrap();
        let err = store.get(&sha).unwrap_err();
        assert!(matches!(err, BlobError::Corrupt { .. }), "{err}");
        // A good copy replaces it.
        store.put(b"hello pup").unwrap();
        assert_eq!(store.get(&sha).unwrap(), b"hello pup");
        assert!(matches!(
            store.get(&"0".repeat(64)),
            Err(BlobError::Missing { .. })
        ));
        assert!(matches!(
            store.get("../etc/passwd"),
            Err(BlobError::Missing { .. })
        ));
        assert!(store.put_expecting(&"0".repeat(64), b"x").is_err());
    }
}
