//! `pedigree manager`: keeps the pedigree, the terrain pool and the job
//! queue of one run, answers workers over zenoh, and never trains. All
//! state is in the store; the in-memory view is reloaded after every change,
//! so a killed manager restarts where it stood.
//!
//! | file | holds |
//! | --- | --- |
//! | this one | the state machine: open or resume a run, import, reload the view |
//! | `plan.rs` | the policy's next jobs queued, mutants proposed, candidates settled |
//! | `requests.rs` | the workers' claims, progress, uploads, blob fetches, reports, liveliness; lease expiry |
//! | `serve.rs` | the zenoh loop that feeds the state machine |
//! | `tests.rs` | lease, fencing and retry rules under a manual clock |

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use pedigree_evo::config::EvolveConfig;
use pedigree_evo::dag::Pedigree;
use pedigree_evo::ids::{JobId, SpeciesId, TerrainId};
use pedigree_evo::job::{
    self, EvalSpec, JobSpec, ParentRef, Progress, SpeciesRef, TerrainRef, TrainSpec,
};
use pedigree_evo::records::{
    Job, JobState, LeaseRow, Provenance, ScoreMatrix, Species, Terrain, TerrainStatus,
};
use pedigree_evo::run::{Import, RunDefinition};
use pedigree_evo::selection::{self, Action, RunPlan, SelectionPolicy, State};
use pedigree_proto::CheckpointRef;

use crate::blob::{BlobError, BlobStore};
use crate::control::{self, Keys};
use crate::store::{self, Fence, NewSpecies, Store};
use crate::wire::{
    self, Ack, BlobKind, BlobReply, ClaimReply, ClaimRequest, JobReport, Lease, Outcome, Upload,
    MAX_BLOB_BYTES, MAX_CONTROL_BYTES,
};

mod plan;
mod requests;
mod serve;
#[cfg(test)]
mod tests;

pub use serve::run;

/// Where `pedigree manager` keeps its run and listens.
#[derive(Debug, Clone)]
pub struct ManagerOptions {
    /// Where run folders go (`<out>/<name>/`).
    pub out: PathBuf,
    /// Override of `control.listen`.
    pub listen: Option<String>,
}

/// The run folder of `cfg` under `out`.
pub fn run_dir(out: &Path, cfg: &EvolveConfig) -> PathBuf {
    out.join(&cfg.name)
}

/// The manager's state machine, apart from the wire.
pub struct Manager {
    cfg: EvolveConfig,
    dir: PathBuf,
    store: Store,
    blobs: BlobStore,
    policy: Box<dyn SelectionPolicy + Send>,
    rng: ChaCha8Rng,
    /// Worker sessions `(id, session)` known to be alive: a token is up,
    /// or it claimed or sent progress with its lease's key.
    alive: HashSet<(String, String)>,
    /// The tokens up for each worker session, by incarnation: the
    /// session is gone when the last of them is.
    tokens: HashMap<(String, String), HashSet<String>>,
    /// Until then, leases of workers not (yet) seen are not released.
    grace_until: f64,
    /// When [`Manager::tick`] last ran (by the monotonic clock, which goes
    /// on while the process is stopped).
    last_tick: Option<Instant>,
    /// Messages dropped as malformed or oversized.
    pub malformed: u64,
    complete: bool,
    view: View,
    /// Workers told (in the run's log) that a CUDA job waits for a GPU.
    told_no_gpu: HashSet<String>,
}

#[derive(Default)]
struct View {
    dag: Pedigree,
    species: Vec<Species>,
    terrains: Vec<Terrain>,
    scores: ScoreMatrix,
    jobs: Vec<Job>,
}

impl Manager {
    /// Opens (or resumes) `run` in `dir`. A resumed run must have been
    /// started with the same config (endpoints, worker count and cluster aside).
    pub fn open(run: RunDefinition, dir: &Path) -> Result<Manager> {
        Manager::open_with_clock(run, dir, Arc::new(store::SystemClock))
    }

    /// [`Manager::open`] reading the time from `clock`: lease ages, the
    /// start-up grace and the store's timestamps (tests drive a
    /// [`store::ManualClock`]).
    pub fn open_with_clock(
        run: RunDefinition,
        dir: &Path,
        clock: Arc<dyn store::Clock>,
    ) -> Result<Manager> {
        let RunDefinition {
            config: cfg,
            policy,
            extra_config,
            imports,
        } = run;
        let mut store = Store::open_with_clock(&store::store_path(dir), clock)?;
        if let Some(extra) = &extra_config {
            match store.meta("run_config")? {
                None => store.set_meta("run_config", extra)?,
                Some(old) if &old != extra => bail!(
                    "run {} in {} was started with another config; give the run a new `name` (or move the folder away) to start afresh",
                    cfg.name,
                    dir.display()
                ),
                Some(_) => {}
            }
        }
        let blobs = BlobStore::open(dir.join("blobs"))?;
        let mut comparable = cfg.clone();
        comparable.control = Default::default();
        comparable.cluster = Default::default();
        comparable.jobs.learner_device = Default::default();
        comparable.workers = 0;
        let text = toml::to_string(&comparable).context("serialising the config")?;
        match store.meta("config")? {
            None => {
                store.set_meta("config", &text)?;
                store.set_meta("name", &cfg.name)?;
                for g in &cfg.pool.terrains {
                    store.insert_terrain(g, None, TerrainStatus::Active, 0)?;
                }
                store.event(&format!(
                    "run {} started with {} gen-0 terrains",
                    cfg.name,
                    cfg.pool.terrains.len()
                ))?;
            }
            Some(old) if old != text => bail!(
                "run {} in {} was started with another config; give the run a new `name` (or move the folder away) to start afresh",
                cfg.name,
                dir.display()
            ),
            Some(_) => {
                store.refresh_leases()?;
                store.event("manager restarted; resuming from the store")?;
            }
        }
        let malformed = store
            .meta("malformed")?
            .and_then(|m| m.parse().ok())
            .unwrap_or(0);
        let grace_until = store.now() + cfg.jobs.lease_s.min(5.0);
        let seed = cfg.seed;
        let mut m = Manager {
            cfg,
            dir: dir.to_path_buf(),
            store,
            blobs,
            policy,
            rng: ChaCha8Rng::seed_from_u64(seed),
            alive: HashSet::new(),
            tokens: HashMap::new(),
            grace_until,
            last_tick: None,
            malformed,
            complete: false,
            view: View::default(),
            told_no_gpu: HashSet::new(),
        };
        m.reload()?;
        // Mutation draws continue where they stood, not from the seed again.
        let drawn = m
            .view
            .terrains
            .iter()
            .filter(|t| t.parent.is_some())
            .count();
        m.rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(drawn as u64 * 7919));
        for import in &imports {
            m.import(import)?;
        }
        m.plan()?;
        Ok(m)
    }

    /// Adds a species from a checkpoint trained elsewhere, once: a job of
    /// the same name means it is in already.
    fn import(&mut self, import: &Import) -> Result<()> {
        let named =
            |j: &Job| matches!(&j.spec, JobSpec::Train { train, .. } if train.name == import.name);
        if self.view.jobs.iter().any(named) {
            return Ok(());
        }
        let what = format!(
            "{} (checkpoint {})",
            import.name,
            import.checkpoint.display()
        );
        let manifest = pedigree_learn::checkpoint::read_manifest(&import.checkpoint)
            .with_context(|| what.clone())?;
        let bytes =
            crate::blob::pack_checkpoint(&import.checkpoint).with_context(|| what.clone())?;
        let blob = self.blobs.put(&bytes)?;
        let mut terrains = Vec::new();
        for g in &import.niche {
            let t = self
                .view
                .terrains
                .iter()
                .find(|t| t.genome == *g)
                .ok_or_else(|| anyhow!("{what}: niche terrain {g} is not in the pool"))?;
            terrains.push(TerrainRef {
                id: t.id,
                genome: t.genome,
            });
        }
        let spec = JobSpec::Train {
            train: TrainSpec {
                name: import.name.clone(),
                generation: 0,
                terrains: terrains.clone(),
                parents: Vec::new(),
                job_toml: format!("# imported from {}\n", import.checkpoint.display()),
                learner_device: Default::default(),
            },
            eval: self.eval_spec(Vec::new(), Vec::new())?,
        };
        let new = NewSpecies {
            generation: 0,
            blob,
            niche: terrains.iter().map(|t| t.id).collect(),
            provenance: Provenance {
                schedule: pedigree_proto::BlendSchedule::Constant { weight: 0.0 },
                budget: Default::default(),
                iterations: manifest.provenance.iteration,
                env_steps: manifest.provenance.env_steps,
                train_s: 0.0,
                eval_s: 0.0,
                worker: Provenance::IMPORTED.into(),
                log: None,
                along: Vec::new(),
            },
            parents: Vec::new(),
        };
        let id = self.store.import_species(&spec, &new)?;
        self.store
            .event(&format!("species s{id}: {what} imported"))?;
        self.reload()
    }

    /// Replaces the selection policy (the default is [`DefaultPolicy`]).
    pub fn set_policy(&mut self, policy: Box<dyn SelectionPolicy + Send>) {
        self.policy = policy;
    }

    /// Whether the run is complete.
    pub fn is_complete(&self) -> bool {
        self.complete
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Reloads the jobs and their leases alone: after a change that
    /// touched nothing else (a lease granted, released or moved on, a job
    /// queued). At hundreds of workers the full [`Manager::reload`] after
    /// every claim was most of the manager's time.
    pub(super) fn reload_jobs(&mut self) -> Result<()> {
        self.view.jobs = self.store.jobs()?;
        Ok(())
    }

    /// Reloads job `id` alone (new, or changed by a lease or a result).
    pub(super) fn reload_job(&mut self, id: JobId) -> Result<()> {
        let job = self.store.job(id)?;
        match self.view.jobs.binary_search_by_key(&id, |j| j.id) {
            Ok(i) => self.view.jobs[i] = job,
            Err(i) => self.view.jobs.insert(i, job),
        }
        Ok(())
    }

    /// Adds to the view what a train result added to the store: the
    /// species newer than the view's newest, their parents and their
    /// scores (species rows never change once inserted). Reading every
    /// species and score after each result was what the manager spent
    /// longest on at 256 workers once claims reloaded one job.
    pub(super) fn reload_new_species(&mut self) -> Result<()> {
        let newest = SpeciesId(self.view.species.last().map_or(0, |s| s.id.0));
        let added = self.store.species_after(newest)?;
        if added.is_empty() {
            return Ok(());
        }
        let mut parents_of: std::collections::HashMap<SpeciesId, Vec<SpeciesId>> =
            Default::default();
        for e in self.store.edges_to_species_after(newest)? {
            parents_of.entry(e.child).or_default().push(e.parent);
        }
        for s in added {
            let parents = parents_of.remove(&s.id).unwrap_or_default();
            self.view
                .dag
                .insert(s.id, s.generation, &parents)
                .map_err(|e| {
                    anyhow!(
                        "{}: the stored pedigree is broken: {e}",
                        self.store.path().display()
                    )
                })?;
            self.view.species.push(s);
        }
        for e in self.store.evaluations_of_species_after(newest)? {
            self.view.scores.insert((e.species, e.terrain), e);
        }
        Ok(())
    }

    /// Reloads the whole view from the store.
    pub(super) fn reload(&mut self) -> Result<()> {
        self.reload_records()?;
        self.reload_jobs()
    }

    /// Reloads all but the jobs: species, pedigree, terrains, scores (a
    /// result came in; its job is reloaded on its own).
    pub(super) fn reload_records(&mut self) -> Result<()> {
        self.view.dag = Pedigree::new();
        self.view.species.clear();
        self.view.scores.clear();
        // Every species is newer than none.
        self.reload_new_species()?;
        self.view.terrains = self.store.terrains()?;
        Ok(())
    }

    /// Sets the run's figures as Prometheus gauges (served where the
    /// manager has an endpoint, a no-op elsewhere); once a second, from
    /// the view it already holds.
    pub(super) fn export_gauges(&self) {
        let v = &self.view;
        let g = |name: &'static str, value: f64| metrics::gauge!(name).set(value);
        g("pedigree_manager_species", v.species.len() as f64);
        g(
            "pedigree_manager_generation",
            v.species.iter().map(|s| s.generation).max().unwrap_or(0) as f64,
        );
        g(
            "pedigree_manager_annecs",
            v.terrains.iter().filter(|t| t.admitted).count() as f64,
        );
        g(
            "pedigree_manager_terrains_active",
            v.terrains
                .iter()
                .filter(|t| t.status == TerrainStatus::Active)
                .count() as f64,
        );
        for state in [
            JobState::Queued,
            JobState::Leased,
            JobState::Done,
            JobState::Failed,
        ] {
            let n = v.jobs.iter().filter(|j| j.state == state).count();
            metrics::gauge!("pedigree_manager_jobs", "state" => state.as_str()).set(n as f64);
        }
        let now = self.store.now();
        let leases: Vec<&LeaseRow> = v.jobs.iter().filter_map(|j| j.lease.as_ref()).collect();
        g("pedigree_manager_leases", leases.len() as f64);
        g(
            "pedigree_manager_lease_silence_max_seconds",
            leases
                .iter()
                .map(|l| (now - l.last_seen).max(0.0))
                .fold(0.0, f64::max),
        );
        g("pedigree_manager_workers_alive", self.alive.len() as f64);
        g(
            "pedigree_manager_complete",
            if self.complete { 1.0 } else { 0.0 },
        );
        metrics::counter!("pedigree_manager_messages_dropped_total").absolute(self.malformed);
    }

    pub(super) fn state(&self) -> State<'_> {
        state_of(&self.cfg, &self.view)
    }

    pub(super) fn terrain_ref(&self, id: TerrainId) -> Result<TerrainRef> {
        let t = self
            .view
            .terrains
            .iter()
            .find(|t| t.id == id)
            .ok_or_else(|| anyhow!("terrain {id} is not in the store"))?;
        Ok(TerrainRef {
            id,
            genome: t.genome,
        })
    }

    pub(super) fn species_ref(&self, id: SpeciesId) -> Result<SpeciesRef> {
        let s = self
            .view
            .species
            .iter()
            .find(|s| s.id == id)
            .ok_or_else(|| anyhow!("species {id} is not in the store"))?;
        Ok(SpeciesRef {
            id,
            name: s.name.clone(),
            blob: s.blob.clone(),
        })
    }
}

fn state_of<'a>(cfg: &'a EvolveConfig, v: &'a View) -> State<'a> {
    State {
        config: cfg,
        dag: &v.dag,
        species: &v.species,
        terrains: &v.terrains,
        scores: &v.scores,
        jobs: &v.jobs,
    }
}
