//! `pedigree verify`: whether a run folder is whole. It reads the store,
//! the blobs and the workers' checkpoints and says, check by check, what
//! it looked at and what it found wrong. Crash, kill and full-disk tests
//! end with it, and so can a person who is not sure.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use anyhow::Result;
use pedigree_evo::dag::Pedigree;
use pedigree_evo::job::JobSpec;
use pedigree_evo::records::JobState;
use pedigree_learn::checkpoint::{sha256_hex, MANIFEST_KIND};
use serde::Serialize;

use crate::blob::{self, BlobStore};
use crate::store::{self, Store};

/// One check: how many things it looked at, and each problem found.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    /// What it checks.
    pub name: &'static str,
    /// How many items it looked at.
    pub items: usize,
    /// What is wrong, one line each, naming the file or row.
    pub problems: Vec<String>,
    /// Facts worth knowing that are not damage (a quarantined blob, a
    /// temporary file a killed writer left).
    pub notes: Vec<String>,
}

/// Every check of one run folder.
#[derive(Debug, Clone, Serialize)]
pub struct Verification {
    /// The run folder.
    pub run: PathBuf,
    /// The checks, in order.
    pub checks: Vec<Check>,
}

impl Verification {
    /// True when no check found a problem.
    pub fn ok(&self) -> bool {
        self.checks.iter().all(|c| c.problems.is_empty())
    }

    /// A table a person reads.
    pub fn text(&self) -> String {
        let mut out = format!("{}\n", self.run.display());
        for c in &self.checks {
            out += &format!(
                "  {:<12} {:>6} checked  {}\n",
                c.name,
                c.items,
                if c.problems.is_empty() {
                    "ok".to_string()
                } else {
                    format!("{} problem(s)", c.problems.len())
                }
            );
            for p in &c.problems {
                out += &format!("      ✗ {p}\n");
            }
            for n in &c.notes {
                out += &format!("      · {n}\n");
            }
        }
        out += if self.ok() {
            "whole: nothing is damaged\n"
        } else {
            "DAMAGED: see the problems above\n"
        };
        out
    }
}

/// Checks the run folder `run_dir`.
pub fn verify(run_dir: &Path) -> Result<Verification> {
    let store = store::open_run(run_dir)?;
    let blobs = BlobStore::open(run_dir.join("blobs"))?;
    let checks = vec![
        check_store(&store)?,
        check_pedigree(&store)?,
        check_jobs(&store)?,
        check_events(&store)?,
        check_species_blobs(&store, &blobs)?,
        check_blob_folder(&run_dir.join("blobs"), &blobs),
        check_checkpoints(&run_dir.join("workers")),
    ];
    Ok(Verification {
        run: run_dir.to_path_buf(),
        checks,
    })
}

fn check(name: &'static str) -> Check {
    Check {
        name,
        items: 0,
        problems: Vec::new(),
        notes: Vec::new(),
    }
}

fn check_store(store: &Store) -> Result<Check> {
    let mut c = check("store");
    c.items = 1;
    c.problems = store
        .integrity_problems()?
        .into_iter()
        .map(|p| format!("{}: {p}", store.path().display()))
        .collect();
    Ok(c)
}

/// Acyclic, every parent a species, every child a generation below none
/// of its parents.
fn check_pedigree(store: &Store) -> Result<Check> {
    let mut c = check("pedigree");
    let mut species = store.species()?;
    species.sort_by_key(|s| s.id.0);
    let edges = store.edges()?;
    let generation: HashMap<_, _> = species.iter().map(|s| (s.id, s.generation)).collect();
    let mut parents: HashMap<_, Vec<_>> = HashMap::new();
    for e in &edges {
        parents.entry(e.child).or_default().push(e.parent);
    }
    let mut dag = Pedigree::new();
    for s in &species {
        c.items += 1;
        let ps = parents.remove(&s.id).unwrap_or_default();
        for p in &ps {
            match generation.get(p) {
                None => c
                    .problems
                    .push(format!("{} has parent {p}, not a species", s.name)),
                Some(&g) if g >= s.generation => c.problems.push(format!(
                    "{} (generation {}) has parent {p} of generation {g}",
                    s.name, s.generation
                )),
                Some(_) => {}
            }
        }
        // Species are inserted in id order, so a parent with a larger id
        // (or a cycle) is refused here.
        if let Err(e) = dag.insert(s.id, s.generation, &ps) {
            c.problems.push(format!("{}: {e}", s.name));
        }
    }
    for child in parents.keys() {
        c.problems
            .push(format!("edges name child {child}, which is not a species"));
    }
    if !dag.is_acyclic() {
        c.problems.push("the pedigree has a cycle".into());
    }
    Ok(c)
}

/// Each finished train job produced exactly one species (the schema
/// allows at most one), and no species comes from a job that is not done.
fn check_jobs(store: &Store) -> Result<Check> {
    let mut c = check("jobs");
    let jobs = store.jobs()?;
    let species = store.species()?;
    let mut products: HashMap<_, usize> = HashMap::new();
    for s in &species {
        *products.entry(s.job).or_default() += 1;
    }
    for j in &jobs {
        c.items += 1;
        let n = products.remove(&j.id).unwrap_or(0);
        let trains = matches!(j.spec, JobSpec::Train { .. });
        match (j.state, trains, n) {
            (JobState::Done, true, 1) | (_, false, 0) => {}
            (JobState::Done, true, n) => c.problems.push(format!(
                "job {} is done but has {n} species (one expected)",
                j.id
            )),
            (state, _, n) if n > 0 => c
                .problems
                .push(format!("job {} is {state:?} yet has {n} species", j.id)),
            _ => {}
        }
    }
    for (job, n) in products {
        c.problems.push(format!(
            "{n} species name job {job}, which is not in the store"
        ));
    }
    Ok(c)
}

/// The species are those the event log says joined, each from the job
/// the log names: nothing was added, lost or attributed twice outside the
/// manager's own record of what happened.
fn check_events(store: &Store) -> Result<Check> {
    let mut c = check("events");
    let mut told: BTreeSet<(i64, i64)> = BTreeSet::new();
    for (_, text) in store.events()? {
        c.items += 1;
        // "job 7: species s4 (generation 1, …) joined the pedigree …"
        let Some(rest) = text.strip_prefix("job ") else {
            continue;
        };
        let Some((job, rest)) = rest.split_once(": species s") else {
            continue;
        };
        if !rest.contains("joined the pedigree") {
            continue;
        }
        let id = rest
            .split(|ch: char| !ch.is_ascii_digit())
            .next()
            .unwrap_or("");
        match (job.parse(), id.parse()) {
            (Ok(job), Ok(id)) => {
                if !told.insert((job, id)) {
                    c.problems
                        .push(format!("the event log has job {job} → species s{id} twice"));
                }
            }
            _ => c
                .problems
                .push(format!("an event that cannot be read: {text}")),
        }
    }
    let stored: BTreeSet<(i64, i64)> = store.species()?.iter().map(|s| (s.job.0, s.id.0)).collect();
    for (job, id) in stored.difference(&told) {
        c.problems.push(format!(
            "species s{id} (job {job}) is in the store but the event log never says it joined"
        ));
    }
    for (job, id) in told.difference(&stored) {
        c.problems.push(format!(
            "the event log says job {job} made species s{id}, which is not in the store"
        ));
    }
    Ok(c)
}

/// Every species' checkpoint bundle and training log is in the blob store
/// and hashes to its name; each bundle's weights match its manifest.
fn check_species_blobs(store: &Store, blobs: &BlobStore) -> Result<Check> {
    let mut c = check("species");
    for s in store.species()? {
        c.items += 1;
        match blobs.get(&s.blob) {
            Ok(bytes) => {
                if let Err(e) = blob::check_bundle(&bytes) {
                    c.problems
                        .push(format!("{}: bundle {}: {e:#}", s.name, s.blob));
                }
            }
            Err(e) => c.problems.push(format!("{}: {e}", s.name)),
        }
        if let Some(log) = &s.provenance.log {
            if let Err(e) = blobs.get(log) {
                c.problems.push(format!("{}: training log: {e}", s.name));
            }
        }
    }
    Ok(c)
}

/// Every file in `blobs/` hashes to its name.
fn check_blob_folder(dir: &Path, blobs: &BlobStore) -> Check {
    let mut c = check("blobs");
    let Ok(entries) = std::fs::read_dir(dir) else {
        return c;
    };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for name in names {
        if name.ends_with(".corrupt") {
            c.notes.push(format!("{name}: quarantined earlier"));
        } else if pedigree_learn::checkpoint::is_temp_name(&name) {
            c.notes.push(format!(
                "{name}: a temporary file an interrupted write left (never read)"
            ));
        } else {
            c.items += 1;
            if let Err(e) = blobs.get(&name) {
                c.problems.push(e.to_string());
            }
        }
    }
    c
}

/// Every checkpoint manifest under the workers' folders names a weights
/// file of its size and hash.
fn check_checkpoints(workers: &Path) -> Check {
    let mut c = check("checkpoints");
    let mut manifests = Vec::new();
    find_json(workers, &mut manifests);
    manifests.sort();
    for path in manifests {
        let Ok(text) = std::fs::read(&path) else {
            c.problems.push(format!("{}: unreadable", path.display()));
            continue;
        };
        let Ok(value) = serde_json::from_slice::<serde_json::Value>(&text) else {
            // Not JSON at all: not a manifest pedigree wrote whole.
            if path.file_name().is_some_and(|n| n == "latest.json") {
                c.problems
                    .push(format!("{}: not valid JSON", path.display()));
            }
            continue;
        };
        if value.get("kind").and_then(|k| k.as_str()) != Some(MANIFEST_KIND) {
            continue;
        }
        c.items += 1;
        let m = match pedigree_learn::checkpoint::parse_manifest(&text, &path) {
            Ok(m) => m,
            Err(e) => {
                c.problems.push(e.to_string());
                continue;
            }
        };
        let weights = path.with_file_name(&m.weights.file);
        match std::fs::read(&weights) {
            Ok(bytes) if bytes.len() as u64 != m.weights.bytes => c.problems.push(format!(
                "{}: {} bytes, its manifest says {}",
                weights.display(),
                bytes.len(),
                m.weights.bytes
            )),
            Ok(bytes) if sha256_hex(&bytes) != m.weights.sha256 => c.problems.push(format!(
                "{}: does not hash to its manifest's sha256",
                weights.display()
            )),
            Ok(_) => {}
            Err(e) => c.problems.push(format!("{}: {e}", weights.display())),
        }
    }
    c
}

fn find_json(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.filter_map(|e| e.ok()) {
        let p = e.path();
        if p.is_dir() {
            find_json(&p, out);
        } else if p.extension().is_some_and(|x| x == "json") {
            out.push(p);
        }
    }
}
