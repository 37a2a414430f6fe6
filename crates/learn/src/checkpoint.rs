//! Checkpoints: safetensors weights plus a JSON manifest that says what the
//! weights are for (obs/action spec with the layout hash, architecture,
//! normaliser), where they came from (parents, schedule, iteration, env
//! steps, seed, code revision) and their sha256. A training checkpoint also
//! carries the optimiser moments (a second safetensors file), the learning
//! rate, the RNG state and the envs' state, so a resumed run continues the
//! same curve.
//!
//! Every file is written to a temporary name in the same folder, synced and
//! renamed, and the manifest goes last: a checkpoint exists once its
//! manifest does, and a crash never leaves a half-written one behind a
//! valid name.

use std::io::Write;
use std::path::{Path, PathBuf};

use pedigree_proto::{BlendSchedule, PolicyConfig, PpoConfig};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::{Device, Tensor};

use crate::error::LearnError;
use crate::policy::ActorCritic;
use crate::ppo::Ppo;

/// Bumped whenever the manifest or the tensor names change meaning.
pub const FORMAT_VERSION: u32 = 1;
/// The `kind` field of a policy manifest.
pub const MANIFEST_KIND: &str = "pedigree-policy";

/// The observation and action spec a policy was trained for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub action_dim: usize,
    /// `ObsLayout::hash()` as 16 hex digits (none for envs without a layout,
    /// e.g. the pendulum sanity task).
    pub layout_hash: Option<String>,
}

impl EnvSpec {
    /// The spec of envs with this observation layout (the pup's).
    pub fn of_layout(layout: &pedigree_proto::ObsLayout) -> EnvSpec {
        EnvSpec {
            obs_dim: layout.obs_dim(),
            action_dim: layout.action_dim(),
            layout_hash: Some(format!("{:016x}", layout.hash())),
        }
    }
}

/// One tensor file next to the manifest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileRef {
    /// File name, relative to the manifest's folder.
    pub file: String,
    /// Size in bytes.
    pub bytes: u64,
    /// sha256 of the file, lowercase hex.
    pub sha256: String,
}

/// Where a policy came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// Run name.
    pub run: String,
    /// Parents' weight hashes (empty for a gen-0 specialist).
    pub parents: Vec<String>,
    /// The BC/RL blend schedule.
    pub schedule: BlendSchedule,
    /// Learner iterations completed.
    pub iteration: u64,
    /// Env steps consumed.
    pub env_steps: u64,
    /// Learner seed.
    pub seed: u64,
    /// `git describe` of the code that wrote it (or `unknown`).
    pub code_revision: String,
    /// Seconds since the Unix epoch.
    pub created_unix: u64,
}

/// ChaCha8 state: seed, stream and word position.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// 32-byte seed, hex.
    pub seed: String,
    /// Stream number.
    pub stream: u64,
    /// Word position (a u128, as a decimal string for JSON).
    pub word_pos: String,
}

impl RngState {
    /// Captures `rng`.
    pub fn of(rng: &ChaCha8Rng) -> RngState {
        RngState {
            seed: hex(&rng.get_seed()),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    /// Rebuilds the generator.
    pub fn restore(&self) -> Result<ChaCha8Rng, String> {
        use rand::SeedableRng;
        let bytes = unhex(&self.seed).ok_or("rng.seed is not hex")?;
        let seed: [u8; 32] = bytes.try_into().map_err(|_| "rng.seed is not 32 bytes")?;
        let pos: u128 = self
            .word_pos
            .parse()
            .map_err(|_| "rng.word_pos is not an integer")?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

/// What a training run needs beyond the weights to continue exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Adam moments.
    pub optimizer: FileRef,
    /// Adam steps taken.
    pub adam_steps: u64,
    /// Current learning rate.
    pub learning_rate: f64,
    /// PPO hyper-parameters in force.
    pub ppo: PpoConfig,
    /// Learner RNG (sampling noise, minibatch order).
    pub rng: RngState,
    /// The envs' own state (curricula, counters), opaque to the learner.
    pub env_state: serde_json::Value,
    /// Seconds of training so far (the wall-clock budget continues from it).
    pub elapsed_s: f64,
}

/// The JSON manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`MANIFEST_KIND`].
    pub kind: String,
    /// [`FORMAT_VERSION`] at writing.
    pub format_version: u32,
    /// Observation/action spec.
    pub spec: EnvSpec,
    /// The network's shape (layers, activation, σ parameterisation).
    pub policy: PolicyConfig,
    /// Trainable scalars.
    pub parameters: i64,
    /// Observations folded into the normaliser (its mean/var are the
    /// `normalizer.*` tensors of the weights file).
    pub normalizer_count: f64,
    /// Where it came from.
    pub provenance: Provenance,
    /// The policy weights.
    pub weights: FileRef,
    /// Present in training checkpoints.
    pub train: Option<TrainState>,
}

/// A checkpoint read back and checked.
pub struct Loaded {
    /// Its manifest.
    pub manifest: Manifest,
    /// The manifest's path (`latest.json` when a folder was given).
    pub path: PathBuf,
    /// The policy with its weights and normaliser.
    pub policy: ActorCritic,
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

/// sha256 of `bytes`, lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// Writes `bytes` to `path` atomically (temp file in the same folder, fsync, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), LearnError> {
    let mut tmp = temp_beside(path)?;
    tmp.write_all(bytes).map_err(|e| LearnError::io(path, e))?;
    persist_synced(tmp, path)
}

/// Whether `name` is a temporary file a write of this module goes
/// through (`.<target>.<random>.tmp`), or one of the older `.tmp<random>`
/// names.
pub fn is_temp_name(name: &str) -> bool {
    name.starts_with(".tmp") || (name.starts_with('.') && name.ends_with(".tmp"))
}

/// The random characters of a temporary file's name.
const TEMP_RANDOM_CHARS: usize = 8;

/// The temporary file a write of `path` goes through,
/// `.<name>.<random>.tmp` beside it. Such files that a killed writer of
/// the same target left are removed first: a target has one writer at a
/// time (the folder locks see to it), so any other is stale. So a killed
/// checkpoint's bytes go the next time its target is written (`latest.json`
/// at every checkpoint, an iteration's files when a resumed run reaches
/// that iteration again).
fn temp_beside(path: &Path) -> Result<tempfile::NamedTempFile, LearnError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let prefix = format!(".{name}.");
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let n = e.file_name();
            let n = n.to_string_lossy();
            let middle = n
                .strip_prefix(&prefix)
                .and_then(|rest| rest.strip_suffix(".tmp"));
            // Exactly the random part: not another target's temp that
            // shares this one's name as a prefix.
            if middle.is_some_and(|m| {
                m.len() == TEMP_RANDOM_CHARS && m.chars().all(|c| c.is_ascii_alphanumeric())
            }) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    tempfile::Builder::new()
        .prefix(&prefix)
        .suffix(".tmp")
        .rand_bytes(TEMP_RANDOM_CHARS)
        .tempfile_in(dir)
        .map_err(|e| LearnError::io(dir, e))
}

/// Syncs a finished temp file (in `path`'s folder) and renames it to `path`.
fn persist_synced(tmp: tempfile::NamedTempFile, path: &Path) -> Result<(), LearnError> {
    tmp.as_file()
        .sync_all()
        .map_err(|e| LearnError::io(path, e))?;
    tmp.persist(path)
        .map_err(|e| LearnError::io(path, e.error))?;
    // The rename itself is durable once the folder is synced.
    if let Ok(d) = std::fs::File::open(path.parent().unwrap_or(Path::new("."))) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Writes named tensors to `dir/file` atomically and returns its size and
/// hash. tch writes only to paths, so it writes the temp file itself, which
/// is then read back once for the hash and renamed into place.
fn write_tensors(
    dir: &Path,
    file: &str,
    tensors: &[(String, Tensor)],
) -> Result<FileRef, LearnError> {
    let path = dir.join(file);
    let tmp = temp_beside(&path)?;
    let cpu: Vec<(String, Tensor)> = tensors
        .iter()
        .map(|(n, t)| (n.clone(), t.to_device(Device::Cpu).contiguous()))
        .collect();
    Tensor::write_safetensors(&cpu, tmp.path())?;
    let bytes = std::fs::read(tmp.path()).map_err(|e| LearnError::io(tmp.path(), e))?;
    persist_synced(tmp, &path)?;
    Ok(FileRef {
        file: file.to_string(),
        bytes: bytes.len() as u64,
        sha256: sha256_hex(&bytes),
    })
}

/// Reads a tensor file, refusing a wrong size or hash before parsing it.
fn read_tensors(
    manifest: &Path,
    dir: &Path,
    r: &FileRef,
) -> Result<Vec<(String, Tensor)>, LearnError> {
    let bytes = read_file_ref(manifest, dir, r)?;
    // Hash verified: parse the bytes already in memory.
    parse_tensors(&bytes).map_err(|message| LearnError::Checkpoint {
        path: dir.join(&r.file),
        message,
    })
}

/// Reads the file `r` names in `dir`, refusing a name that is not a plain
/// file name (naming `manifest`, where it was found), and a wrong size or
/// hash (naming the file).
pub fn read_file_ref(manifest: &Path, dir: &Path, r: &FileRef) -> Result<Vec<u8>, LearnError> {
    let path = dir.join(&r.file);
    let bad = |message: String| LearnError::Checkpoint {
        path: path.clone(),
        message,
    };
    if r.file.contains('/') || r.file.contains('\\') || r.file.starts_with('.') {
        return Err(LearnError::Checkpoint {
            path: manifest.to_path_buf(),
            message: format!("file name `{}` must be a plain file name", r.file),
        });
    }
    let bytes = std::fs::read(&path).map_err(|e| LearnError::io(&path, e))?;
    if bytes.len() as u64 != r.bytes {
        return Err(bad(format!(
            "truncated or overwritten: {} bytes, the manifest says {}",
            bytes.len(),
            r.bytes
        )));
    }
    let got = sha256_hex(&bytes);
    if got != r.sha256 {
        return Err(bad(format!(
            "sha256 is {got}, the manifest says {}",
            r.sha256
        )));
    }
    Ok(bytes)
}

/// Writes `bytes` atomically as `file` in `dir` and describes it.
pub fn write_file_ref(dir: &Path, file: &str, bytes: &[u8]) -> Result<FileRef, LearnError> {
    write_atomic(&dir.join(file), bytes)?;
    Ok(FileRef {
        file: file.to_string(),
        bytes: bytes.len() as u64,
        sha256: sha256_hex(bytes),
    })
}

/// Parses the bytes of a safetensors file into named CPU tensors: the one
/// decoder of a checkpoint's weights (the fuzz target `weights` feeds it
/// outside bytes). Errors say what is wrong, without the file's name.
pub fn parse_tensors(bytes: &[u8]) -> Result<Vec<(String, Tensor)>, String> {
    let parsed = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| format!("not a safetensors file: {e}"))?;
    parsed
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            Tensor::try_from(view)
                .map(|t| (name.clone(), t))
                .map_err(|e| format!("tensor `{name}`: {e}"))
        })
        .collect()
}

/// The inputs of [`save`] beyond the learner.
pub struct SaveRequest<'a> {
    /// Folder to write into (created if missing).
    pub dir: &'a Path,
    /// File stem, e.g. `ckpt_000100`.
    pub stem: &'a str,
    /// Spec of the envs trained on.
    pub spec: &'a EnvSpec,
    /// Where the weights came from: config, parents, iteration, code.
    pub provenance: Provenance,
    /// Learner RNG.
    pub rng: &'a ChaCha8Rng,
    /// Env state from the runner.
    pub env_state: serde_json::Value,
    /// Training seconds so far.
    pub elapsed_s: f64,
}

/// Writes `<stem>.safetensors`, `<stem>.optim.safetensors` and `<stem>.json`
/// (last) into `req.dir`, then points `latest.json` at it. Returns the
/// manifest path.
pub fn save(learner: &Ppo, req: SaveRequest<'_>) -> Result<PathBuf, LearnError> {
    std::fs::create_dir_all(req.dir).map_err(|e| LearnError::io(req.dir, e))?;
    let policy = &learner.policy;
    let mut named: Vec<(String, Tensor)> = policy.vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let weights = write_tensors(req.dir, &format!("{}.safetensors", req.stem), &named)?;
    let optimizer = write_tensors(
        req.dir,
        &format!("{}.optim.safetensors", req.stem),
        &learner.adam.state(),
    )?;
    let manifest = Manifest {
        kind: MANIFEST_KIND.into(),
        format_version: FORMAT_VERSION,
        spec: req.spec.clone(),
        policy: policy.config().clone(),
        parameters: policy.num_parameters(),
        normalizer_count: policy.normalizer().count(),
        provenance: req.provenance,
        weights,
        train: Some(TrainState {
            optimizer,
            adam_steps: learner.adam.steps(),
            learning_rate: learner.learning_rate,
            ppo: learner.cfg.clone(),
            rng: RngState::of(req.rng),
            env_state: req.env_state,
            elapsed_s: req.elapsed_s,
        }),
    };
    let json = serde_json::to_vec_pretty(&manifest).expect("manifest serialises");
    let path = req.dir.join(format!("{}.json", req.stem));
    write_atomic(&path, &json)?;
    write_atomic(&req.dir.join("latest.json"), &json)?;
    Ok(path)
}

/// Reads a manifest (no tensors). The kind and format version are checked
/// before the shape, so a manifest from another version says so.
pub fn read_manifest(path: &Path) -> Result<Manifest, LearnError> {
    let text = std::fs::read(path).map_err(|e| LearnError::io(path, e))?;
    parse_manifest(&text, path)
}

/// Parses a manifest's bytes as [`read_manifest`] does; `path` names it in
/// errors.
pub fn parse_manifest(text: &[u8], path: &Path) -> Result<Manifest, LearnError> {
    let bad = |message: String| LearnError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let value: serde_json::Value = serde_json::from_slice(text)
        .map_err(|e| bad(format!("manifest is not valid JSON: {e}")))?;
    let kind = value.get("kind").and_then(|k| k.as_str()).unwrap_or("");
    if kind != MANIFEST_KIND {
        return Err(bad(format!("kind is `{kind}`, not `{MANIFEST_KIND}`")));
    }
    let version = value.get("format_version").and_then(|v| v.as_u64());
    if version != Some(FORMAT_VERSION as u64) {
        return Err(LearnError::Mismatch {
            path: path.to_path_buf(),
            field: "format_version".into(),
            expected: FORMAT_VERSION.to_string(),
            found: version.map_or("missing".into(), |v| v.to_string()),
        });
    }
    serde_json::from_value(value)
        .map_err(|e| bad(format!("manifest does not have the expected fields: {e}")))
}

/// Loads a policy checkpoint for envs of `spec` onto `device`, refusing a
/// spec mismatch, a truncated file, a wrong hash or missing tensors.
/// `path` is a manifest, or a folder holding `latest.json`.
pub fn load(path: &Path, spec: &EnvSpec, device: Device) -> Result<Loaded, LearnError> {
    let path = manifest_path(path);
    let m = read_manifest(&path)?;
    check_spec(&path, &m, spec)?;
    load_weights(path, m, device)
}

/// [`load`] against the checkpoint's own spec, for a command that has no
/// env to check it against (`pedigree act`); the manifest is read once.
pub fn load_as_written(path: &Path, device: Device) -> Result<Loaded, LearnError> {
    let path = manifest_path(path);
    let m = read_manifest(&path)?;
    load_weights(path, m, device)
}

/// `path`, or its `latest.json` when it is a folder.
fn manifest_path(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join("latest.json")
    } else {
        path.to_path_buf()
    }
}

/// Refuses a manifest whose observation/action sizes or layout hash are
/// not `spec`'s, naming the field.
fn check_spec(path: &Path, m: &Manifest, spec: &EnvSpec) -> Result<(), LearnError> {
    let mismatch = |field: &str, expected: String, found: String| LearnError::Mismatch {
        path: path.to_path_buf(),
        field: field.into(),
        expected,
        found,
    };
    if m.spec.obs_dim != spec.obs_dim {
        return Err(mismatch(
            "spec.obs_dim",
            spec.obs_dim.to_string(),
            m.spec.obs_dim.to_string(),
        ));
    }
    if m.spec.action_dim != spec.action_dim {
        return Err(mismatch(
            "spec.action_dim",
            spec.action_dim.to_string(),
            m.spec.action_dim.to_string(),
        ));
    }
    if m.spec.layout_hash != spec.layout_hash {
        return Err(mismatch(
            "spec.layout_hash",
            format!("{:?}", spec.layout_hash),
            format!(
                "{:?} (another robot, or another observation layout: the hash covers the robot's joint names since layout v2, so checkpoints written before are refused too)",
                m.spec.layout_hash
            ),
        ));
    }
    Ok(())
}

/// The tensors of manifest `m` (at `path`), verified, in a new policy.
fn load_weights(path: PathBuf, m: Manifest, device: Device) -> Result<Loaded, LearnError> {
    let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let tensors = read_tensors(&path, &dir, &m.weights)?;
    let policy = ActorCritic::new(&m.policy, m.spec.obs_dim, m.spec.action_dim, device);
    assign(&path, &dir.join(&m.weights.file), &policy, &tensors)?;
    Ok(Loaded {
        manifest: m,
        path,
        policy,
    })
}

/// Copies `tensors` into the policy's variables; every variable must be
/// present with its shape, and no extra tensor may be left over.
fn assign(
    manifest: &Path,
    file: &Path,
    policy: &ActorCritic,
    tensors: &[(String, Tensor)],
) -> Result<(), LearnError> {
    fit_tensors(policy, tensors).map_err(|message| LearnError::Checkpoint {
        path: file.to_path_buf(),
        message: format!("{message} (the architecture of {})", manifest.display()),
    })
}

/// Copies `tensors` into `policy`'s variables when they fit exactly: every
/// variable present with its shape and a float kind, no tensor left over.
/// Nothing is copied unless all of them fit.
pub fn fit_tensors(policy: &ActorCritic, tensors: &[(String, Tensor)]) -> Result<(), String> {
    let vars = policy.vs.variables();
    for (name, _) in tensors {
        if !vars.contains_key(name) {
            return Err(format!("tensor `{name}` is not part of the architecture"));
        }
    }
    let mut pairs = Vec::with_capacity(vars.len());
    for (name, var) in &vars {
        let Some((_, t)) = tensors.iter().find(|(n, _)| n == name) else {
            return Err(format!("tensor `{name}` is missing"));
        };
        if t.size() != var.size() {
            return Err(format!(
                "tensor `{name}` has shape {:?}, the architecture needs {:?}",
                t.size(),
                var.size()
            ));
        }
        if !t.is_floating_point() {
            return Err(format!(
                "tensor `{name}` is of kind {:?}, not a float",
                t.kind()
            ));
        }
        pairs.push((var, t));
    }
    tch::no_grad(|| {
        for (var, t) in pairs {
            let mut v = var.shallow_clone();
            v.copy_(&t.to_device(var.device()));
        }
    });
    Ok(())
}

/// Restores the optimiser and learning rate of the training checkpoint at
/// `path` (manifest `manifest`) into `learner`, whose policy came from
/// [`load`]; returns the train state.
pub fn restore_training(
    manifest: &Manifest,
    path: &Path,
    learner: &mut Ppo,
) -> Result<TrainState, LearnError> {
    let Some(train) = manifest.train.clone() else {
        return Err(LearnError::Checkpoint {
            path: path.to_path_buf(),
            message: "holds no training state (optimiser, RNG): it can be evaluated or used as a parent, not resumed".into(),
        });
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let tensors = read_tensors(path, dir, &train.optimizer)?;
    learner
        .adam
        .load_state(&tensors, train.adam_steps)
        .map_err(|e| LearnError::Checkpoint {
            path: dir.join(&train.optimizer.file),
            message: e.to_string(),
        })?;
    learner.learning_rate = train.learning_rate;
    Ok(train)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_removes_the_temporary_files_a_killed_writer_of_its_target_left() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        // What a writer killed before its rename leaves, for two targets,
        // and another target whose name starts with this one's.
        for stale in [
            ".latest.json.Ab3dE6gH.tmp",
            ".latest.json.zz00ZZ99.tmp",
            ".it00050.safetensors.q1w2e3r4.tmp",
            ".latest.json.bak.Ab3dE6gH.tmp",
        ] {
            std::fs::write(d.join(stale), b"half").unwrap();
        }
        write_atomic(&d.join("latest.json"), b"{}").unwrap();
        let mut left: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(
            left,
            [
                ".it00050.safetensors.q1w2e3r4.tmp",
                ".latest.json.bak.Ab3dE6gH.tmp",
                "latest.json"
            ],
            "only latest.json's own leftovers go"
        );
        assert_eq!(std::fs::read(d.join("latest.json")).unwrap(), b"{}");
        assert!(left[..2].iter().all(|n| is_temp_name(n)));
        assert!(!is_temp_name("latest.json") && !is_temp_name(".hidden"));
    }
}
