//! `pedigree manager`: keeps the pedigree, the terrain pool and the job
//! queue of one run, answers workers over zenoh, and never trains. All
//! state is in the store; the in-memory view is reloaded after every change,
//! so a killed manager restarts where it stood.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::blob::{BlobError, BlobStore};
use crate::config::EvolveConfig;
use crate::control::{self, Keys};
use crate::dag::Pedigree;
use crate::msg::{
    self, Ack, BlobKind, BlobReply, ClaimReply, ClaimRequest, EvalSpec, JobReport, JobSpec, Lease,
    Outcome, ParentRef, Progress, SpeciesRef, TerrainRef, TrainSpec, Upload, MAX_BLOB_BYTES,
    MAX_CONTROL_BYTES,
};
use crate::selection::{self, Action, DefaultPolicy, RunPlan, SelectionPolicy, State};
use crate::store::{
    self, Evaluation, Fence, Job, JobState, NewSpecies, Provenance, Species, Store, Terrain,
    TerrainStatus,
};

/// What `pedigree manager` is told.
#[derive(Debug, Clone)]
pub struct ManagerOptions {
    /// The evolution config.
    pub config: PathBuf,
    /// Where run folders go (`<out>/<name>/`).
    pub out: PathBuf,
    /// Override of `control.listen`.
    pub listen: Option<String>,
    /// `config` is a sweep (`pedigree sweep`), not an evolution.
    pub sweep: bool,
}

/// The run folder of `cfg` under `out`.
pub fn run_dir(out: &Path, cfg: &EvolveConfig) -> PathBuf {
    out.join(&cfg.name)
}

/// What a run other than the default evolution brings to
/// [`Manager::open_with`].
pub struct RunSetup {
    /// Chooses the jobs.
    pub policy: Box<dyn SelectionPolicy + Send>,
    /// Config text beyond the [`EvolveConfig`] that must match on resume.
    pub extra_config: Option<String>,
    /// Species trained elsewhere, added at the first start.
    pub imports: Vec<Import>,
}

/// A species to add from a checkpoint.
#[derive(Debug, Clone)]
pub struct Import {
    /// Its job's name.
    pub name: String,
    /// The checkpoint manifest.
    pub checkpoint: PathBuf,
    /// The terrains it is a specialist of (in the pool).
    pub niche: Vec<pedigree_proto::TerrainGenome>,
}

/// The manager's state machine, apart from the wire.
pub struct Manager {
    cfg: EvolveConfig,
    dir: PathBuf,
    store: Store,
    blobs: BlobStore,
    policy: Box<dyn SelectionPolicy + Send>,
    rng: ChaCha8Rng,
    /// Workers whose liveliness token is up.
    alive: HashSet<String>,
    /// Until then, leases of workers not (yet) seen are not released.
    grace_until: f64,
    /// Messages dropped as malformed or oversized.
    pub malformed: u64,
    complete: bool,
    view: View,
}

#[derive(Default)]
struct View {
    dag: Pedigree,
    species: Vec<Species>,
    terrains: Vec<Terrain>,
    scores: HashMap<(i64, i64), Evaluation>,
    jobs: Vec<Job>,
}

impl Manager {
    /// Opens (or resumes) the run of `cfg` in `dir`. A resumed run must have
    /// been started with the same config (endpoints and worker count aside).
    pub fn open(cfg: EvolveConfig, dir: &Path) -> Result<Manager> {
        Manager::open_with(
            cfg,
            dir,
            RunSetup {
                policy: Box::new(DefaultPolicy),
                extra_config: None,
                imports: Vec::new(),
            },
        )
    }

    /// Opens (or resumes) a run with its own policy, config and imported
    /// species (a sweep). The extra config must match on resume too.
    pub fn open_with(cfg: EvolveConfig, dir: &Path, setup: RunSetup) -> Result<Manager> {
        Manager::open_with_clock(cfg, dir, setup, Arc::new(store::SystemClock))
    }

    /// [`Manager::open_with`] reading the time from `clock`: lease ages,
    /// the start-up grace and the store's timestamps (tests drive a
    /// [`store::ManualClock`]).
    pub fn open_with_clock(
        cfg: EvolveConfig,
        dir: &Path,
        setup: RunSetup,
        clock: Arc<dyn store::Clock>,
    ) -> Result<Manager> {
        let mut store = Store::open_with_clock(&store::store_path(dir), clock)?;
        if let Some(extra) = &setup.extra_config {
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
            policy: setup.policy,
            rng: ChaCha8Rng::seed_from_u64(seed),
            alive: HashSet::new(),
            grace_until,
            malformed,
            complete: false,
            view: View::default(),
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
        for import in &setup.imports {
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
                worker: "import".into(),
                log: None,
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

    fn reload(&mut self) -> Result<()> {
        let species = self.store.species()?;
        let edges = self.store.edges()?;
        let mut dag = Pedigree::new();
        for s in &species {
            let parents: Vec<i64> = edges
                .iter()
                .filter(|e| e.child == s.id)
                .map(|e| e.parent)
                .collect();
            dag.insert(s.id, s.generation, &parents).map_err(|e| {
                anyhow!(
                    "{}: the stored pedigree is broken: {e}",
                    self.store.path().display()
                )
            })?;
        }
        self.view = View {
            dag,
            species,
            terrains: self.store.terrains()?,
            scores: self
                .store
                .evaluations()?
                .into_iter()
                .map(|e| ((e.species, e.terrain), e))
                .collect(),
            jobs: self.store.jobs()?,
        };
        Ok(())
    }

    fn state(&self) -> State<'_> {
        state_of(&self.cfg, &self.view)
    }

    fn terrain_ref(&self, id: i64) -> Result<TerrainRef> {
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

    fn species_ref(&self, id: i64) -> Result<SpeciesRef> {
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

    fn eval_spec(&self, species: Vec<SpeciesRef>, terrains: Vec<TerrainRef>) -> Result<EvalSpec> {
        let e = &self.cfg.evaluation;
        Ok(EvalSpec {
            species,
            terrains,
            rungs: e.rungs,
            envs_per_rung: e.envs_per_rung,
            max_distance: e.max_distance,
            env_toml: toml::to_string(&self.cfg.job.env)?,
            seed: e.seed,
            stochastic: e.stochastic,
        })
    }

    fn train_job(
        &self,
        terrains: Vec<i64>,
        parents: Vec<(i64, Vec<i64>)>,
        generation: u32,
    ) -> Result<JobSpec> {
        let job_no = self.view.jobs.len() as u64 + 1;
        let kind = if parents.is_empty() {
            &self.cfg.specialist
        } else {
            &self.cfg.child
        };
        let eval_terrains = self.state().active().map(|t| t.id).collect();
        self.run_job(&RunPlan {
            name: format!("g{generation}-j{job_no}"),
            terrains,
            parents,
            generation,
            seed: self.cfg.seed.wrapping_add(job_no),
            kind: kind.clone(),
            init_from: None,
            eval_terrains,
        })
    }

    /// The job of one training run: its job file (the template filled in,
    /// each parent named by its blob) and the evaluation of its product.
    fn run_job(&self, plan: &RunPlan) -> Result<JobSpec> {
        let terrains = &plan.terrains;
        let trefs: Vec<TerrainRef> = terrains
            .iter()
            .map(|&t| self.terrain_ref(t))
            .collect::<Result<_>>()?;
        let mut prefs = Vec::new();
        let mut routing = Vec::new();
        for (p, ts) in &plan.parents {
            let idx: Vec<usize> = ts
                .iter()
                .map(|t| {
                    terrains
                        .iter()
                        .position(|x| x == t)
                        .ok_or_else(|| anyhow!("parent s{p} relabels terrain {t}, which is not among the run's terrains {terrains:?}"))
                })
                .collect::<Result<_>>()?;
            let sref = self.species_ref(*p)?;
            routing.push((sref.blob.clone(), idx.clone()));
            prefs.push(ParentRef {
                species: sref,
                terrains: idx,
            });
        }
        let genomes: Vec<_> = trefs.iter().map(|t| t.genome).collect();
        let mut job = self
            .cfg
            .train_config(&plan.name, plan.seed, &genomes, &routing, &plan.kind);
        if let Some(from) = plan.init_from {
            if !plan.parents.iter().any(|(p, _)| *p == from) {
                bail!("run {}: init_from s{from} must be one of its parents (workers fetch only parents' blobs)", plan.name);
            }
            job.init_from = Some(PathBuf::from(self.species_ref(from)?.blob));
        }
        job.validate()
            .map_err(|e| anyhow!("job {}: {}: {}", plan.name, e.field, e.message))?;
        let eval: Vec<TerrainRef> = plan
            .eval_terrains
            .iter()
            .map(|&t| self.terrain_ref(t))
            .collect::<Result<_>>()?;
        Ok(JobSpec::Train {
            train: TrainSpec {
                name: plan.name.clone(),
                generation: plan.generation,
                terrains: trefs,
                parents: prefs,
                job_toml: toml::to_string(&job)?,
            },
            eval: self.eval_spec(Vec::new(), eval)?,
        })
    }

    /// Asks the policy for work until it has none, queueing each job; marks
    /// the run complete when nothing is left to do or in flight.
    pub fn plan(&mut self) -> Result<()> {
        // Candidate rounds whose job ended by any path (a result, a lease
        // that ran out, a restart in between) get their verdict first.
        self.settle_orphans()?;
        for _ in 0..1000 {
            let action = self.policy.next(&state_of(&self.cfg, &self.view));
            let Some(action) = action else { break };
            match action {
                Action::Specialist { terrain } => {
                    let spec = self.train_job(vec![terrain], Vec::new(), 0)?;
                    let id = self.store.insert_job(&spec)?;
                    self.store
                        .event(&format!("job {id}: specialist on terrain {terrain}"))?;
                }
                Action::Breed {
                    parents,
                    generation,
                    routing,
                } => {
                    let mut union: Vec<i64> = parents
                        .iter()
                        .flat_map(|(_, t)| t.iter().copied())
                        .collect();
                    union.sort_unstable();
                    union.dedup();
                    let names: Vec<String> = parents.iter().map(|(p, _)| format!("s{p}")).collect();
                    let spec = self.train_job(union.clone(), parents, generation)?;
                    let id = self.store.insert_job(&spec)?;
                    self.store.event(&format!(
                        "job {id}: child of {} on terrains {union:?} (generation {generation}; {})",
                        names.join(" × "),
                        match routing {
                            selection::Routing::BestParent => "each terrain relabelled by the better parent",
                            selection::Routing::Specialist => "no complementary pair: each terrain relabelled by the parent trained on it",
                        }
                    ))?;
                }
                Action::Evaluate { species, terrain } => {
                    let srefs = species
                        .iter()
                        .map(|&s| self.species_ref(s))
                        .collect::<Result<_>>()?;
                    let spec = self.eval_spec(srefs, vec![self.terrain_ref(terrain)?])?;
                    let id = self.store.insert_job(&spec_eval(spec))?;
                    self.store.event(&format!(
                        "job {id}: evaluate species {species:?} on terrain {terrain}"
                    ))?;
                }
                Action::Mutate { terrain } => self.propose_mutants(terrain)?,
                Action::Run(plan) => {
                    let spec = self.run_job(&plan)?;
                    let id = self.store.insert_job(&spec)?;
                    self.store.event(&format!(
                        "job {id}: {} on terrains {:?}{}",
                        plan.name,
                        plan.terrains,
                        if plan.parents.is_empty() {
                            String::new()
                        } else {
                            format!(
                                ", parents {}",
                                plan.parents
                                    .iter()
                                    .map(|(p, _)| format!("s{p}"))
                                    .collect::<Vec<_>>()
                                    .join(" × ")
                            )
                        }
                    ))?;
                }
            }
            self.reload()?;
        }
        let open = self
            .view
            .jobs
            .iter()
            .any(|j| matches!(j.state, JobState::Queued | JobState::Leased));
        if !open && !self.complete {
            let check = self.policy.next(&state_of(&self.cfg, &self.view));
            if check.is_none() {
                self.complete = true;
                self.store.set_meta("complete", "1")?;
                self.store.event("run complete")?;
            }
        }
        Ok(())
    }

    fn propose_mutants(&mut self, terrain: i64) -> Result<()> {
        let source = self.terrain_ref(terrain)?;
        let existing: Vec<_> = self.view.terrains.iter().map(|t| t.genome).collect();
        let mut candidates = Vec::new();
        for _ in 0..self.cfg.pool.candidates * 10 {
            if candidates.len() == self.cfg.pool.candidates {
                break;
            }
            let g = source
                .genome
                .mutate(&mut self.rng, self.cfg.pool.mutation_step);
            if !existing.contains(&g) && !candidates.contains(&g) {
                candidates.push(g);
            }
        }
        // The elites (niche holders) stand for the current population.
        let holders: Vec<i64> = self.state().niches().keys().copied().collect();
        let elites: Vec<SpeciesRef> = if holders.is_empty() {
            self.view.species.iter().map(|s| s.id).collect::<Vec<_>>()
        } else {
            holders
        }
        .into_iter()
        .map(|s| self.species_ref(s))
        .collect::<Result<_>>()?;
        let generation = self.view.dag.max_generation();
        let base = self.eval_spec(elites.clone(), Vec::new())?;
        let (job, ids) =
            self.store
                .insert_job_with_candidates(terrain, &candidates, generation, |ids| {
                    let mut spec = base.clone();
                    spec.terrains = ids
                        .iter()
                        .zip(&candidates)
                        .map(|(&id, g)| TerrainRef { id, genome: *g })
                        .collect();
                    spec_eval(spec)
                })?;
        self.store.event(&format!(
            "job {job}: terrain {terrain} mastered; candidates {ids:?} evaluated by species {:?} for the minimal criterion",
            elites.iter().map(|s| s.id).collect::<Vec<_>>()
        ))?;
        Ok(())
    }

    /// Candidates whose evaluate job ended while the manager was down
    /// (its scores are in, its verdict is not) are settled now.
    fn settle_orphans(&mut self) -> Result<()> {
        let ended: Vec<EvalSpec> = self
            .view
            .jobs
            .iter()
            .filter(|j| matches!(j.state, JobState::Done | JobState::Failed))
            .filter_map(|j| match &j.spec {
                JobSpec::Evaluate(e) => Some(e.clone()),
                _ => None,
            })
            .collect();
        for e in ended {
            if self.settle(&e)? {
                self.reload()?;
            }
        }
        Ok(())
    }

    /// Settles the candidate terrains of a finished (or failed) evaluate job.
    fn settle(&mut self, spec: &EvalSpec) -> Result<bool> {
        let candidates: Vec<i64> = spec
            .terrains
            .iter()
            .filter(|t| {
                self.view
                    .terrains
                    .iter()
                    .any(|x| x.id == t.id && x.status == TerrainStatus::Candidate)
            })
            .map(|t| t.id)
            .collect();
        if candidates.is_empty() {
            return Ok(false);
        }
        let verdict = selection::admit(
            &self.cfg,
            &self.view.terrains,
            &candidates,
            &self.view.scores,
        );
        self.store
            .settle_candidates(&candidates, verdict.admit, &verdict.archive)?;
        let text = match verdict.admit {
            Some((id, n)) => format!(
                "terrain {id} admitted (novelty {n:.3}; {} of {} candidates passed the minimal criterion){}",
                verdict.passed.len(),
                candidates.len(),
                if verdict.archive.is_empty() {
                    String::new()
                } else {
                    format!("; archived {:?}", verdict.archive)
                }
            ),
            None => format!(
                "no candidate of {candidates:?} passed the minimal criterion [{}, {}]",
                self.cfg.pool.mc_low, self.cfg.pool.mc_high
            ),
        };
        self.store.event(&text)?;
        Ok(true)
    }

    /// A worker asks for a job.
    pub fn claim(&mut self, req: &ClaimRequest) -> Result<ClaimReply> {
        self.alive.insert(req.worker.clone());
        if self.complete {
            return Ok(ClaimReply::Done);
        }
        // A worker asking for work holds none: a lease still in its name is
        // from before it restarted.
        self.release_where(
            |l| l.worker == req.worker,
            "its worker restarted and asked for a new job",
        )?;
        if self.complete {
            return Ok(ClaimReply::Done);
        }
        match self.store.grant_next(&req.worker)? {
            Some((job, attempt, spec)) => {
                self.store.event(&format!(
                    "job {job} ({}) leased to {} on {} (attempt {attempt})",
                    spec.kind(),
                    req.worker,
                    req.host
                ))?;
                self.reload()?;
                Ok(ClaimReply::Job {
                    lease: Lease {
                        job,
                        attempt,
                        lease_s: self.cfg.jobs.lease_s,
                    },
                    spec: Box::new(spec),
                })
            }
            None => Ok(ClaimReply::Wait { retry_s: 1.0 }),
        }
    }

    /// A worker's progress refreshes its lease.
    pub fn progress(&mut self, p: &Progress) -> Result<()> {
        self.alive.insert(p.worker.clone());
        if self.store.touch_lease(p)? {
            // The view must see it too: lease expiry is judged from it.
            let now = self.store.now();
            if let Some(l) = self
                .view
                .jobs
                .iter_mut()
                .find(|j| j.id == p.job)
                .and_then(|j| j.lease.as_mut())
            {
                l.last_seen = now;
                l.progress = Some(p.clone());
            }
        }
        Ok(())
    }

    /// A worker uploads a checkpoint bundle.
    pub fn upload(&mut self, u: &Upload) -> Ack {
        let checked = match u.kind {
            BlobKind::Checkpoint => crate::blob::check_bundle(&u.bytes),
            BlobKind::TrainingLog => crate::blob::check_training_log(&u.bytes),
        };
        if let Err(e) = checked {
            return Ack::Refused(format!("upload {}: {e:#}", u.sha256));
        }
        match self.blobs.put_expecting(&u.sha256, &u.bytes) {
            Ok(()) => Ack::Accepted,
            Err(e) => Ack::Refused(format!("{e:#}")),
        }
    }

    /// A worker fetches a blob.
    pub fn blob(&mut self, sha: &str) -> BlobReply {
        match self.blobs.get(sha) {
            Ok(bytes) => BlobReply::Found(bytes),
            Err(BlobError::Corrupt { path, got }) => {
                let moved = self.blobs.quarantine(sha).ok();
                let text = format!(
                    "blob {sha} is corrupt in the manager's store ({} hashes to {got}){}",
                    path.display(),
                    moved
                        .map(|m| format!("; moved to {}", m.display()))
                        .unwrap_or_default()
                );
                let _ = self.store.event(&text);
                BlobReply::Missing(text)
            }
            Err(e) => BlobReply::Missing(e.to_string()),
        }
    }

    /// A worker reports a result.
    pub fn report(&mut self, r: &JobReport) -> Result<Ack> {
        self.alive.insert(r.worker.clone());
        let (job, attempt, worker) = (r.lease.job, r.lease.attempt, r.worker.as_str());
        let fence = self.store.fence(job, attempt, worker)?;
        match fence {
            Fence::Refused(why) => {
                self.store.event(&format!("refused a result: {why}"))?;
                return Ok(Ack::Refused(why));
            }
            Fence::AlreadyCounted => return Ok(Ack::Accepted),
            Fence::Current => {}
        }
        let spec = self
            .view
            .jobs
            .iter()
            .find(|j| j.id == job)
            .map(|j| j.spec.clone())
            .ok_or_else(|| anyhow!("job {job} vanished from the view"))?;
        if let Outcome::Abandoned { reason } = &r.outcome {
            if self.store.release_attempt(job, attempt)? {
                self.store.event(&format!(
                    "job {job} attempt {attempt} given back by {worker} ({reason}); queued again"
                ))?;
            }
            self.reload()?;
            return Ok(Ack::Accepted);
        }
        let verdict = match (&r.outcome, &spec) {
            (Outcome::Failed { reason }, _) => Err(reason.clone()),
            (
                Outcome::Trained {
                    blob,
                    iterations,
                    env_steps,
                    train_s,
                    log,
                    scores,
                },
                JobSpec::Train { train, eval },
            ) => self.accept_trained(
                job,
                attempt,
                worker,
                train,
                eval,
                (blob, log.as_deref()),
                (*iterations, *env_steps, *train_s),
                scores,
            ),
            (Outcome::Evaluated { scores }, JobSpec::Evaluate(eval)) => {
                self.accept_evaluated(job, attempt, worker, eval, scores)
            }
            _ => Err(format!(
                "a {} job cannot have that kind of outcome",
                spec.kind()
            )),
        };
        let ack = match verdict {
            Ok(text) => {
                self.store.event(&text)?;
                Ack::Accepted
            }
            Err(reason) => {
                let state = self.store.fail_attempt(
                    job,
                    attempt,
                    &format!("{worker}: {reason}"),
                    self.cfg.jobs.max_attempts,
                )?;
                self.store.event(&format!(
                    "job {job} attempt {attempt} failed on {worker}: {reason}{}",
                    if state == Some(JobState::Failed) {
                        " — job failed for good"
                    } else {
                        ""
                    }
                ))?;
                Ack::Accepted
            }
        };
        self.reload()?;
        self.plan()?;
        Ok(ack)
    }

    #[allow(clippy::too_many_arguments)]
    fn accept_trained(
        &mut self,
        job: i64,
        attempt: u32,
        worker: &str,
        train: &TrainSpec,
        eval: &EvalSpec,
        (blob, log): (&str, Option<&str>),
        (iterations, env_steps, train_s): (u64, u64, f64),
        scores: &[msg::Score],
    ) -> Result<String, String> {
        if let Err(e) = self.blobs.get(blob) {
            return Err(format!("its checkpoint was not uploaded intact: {e}"));
        }
        if let Some(log) = log {
            if let Err(e) = self.blobs.get(log) {
                return Err(format!("its training log was not uploaded intact: {e}"));
            }
        }
        check_scores(&[0], eval, scores)?;
        let job_file = toml::from_str::<pedigree_proto::TrainConfig>(&train.job_toml)
            .map_err(|e| format!("job file: {e}"))?;
        let parents: Vec<(i64, Vec<i64>)> = train
            .parents
            .iter()
            .map(|p| {
                (
                    p.species.id,
                    p.terrains.iter().map(|&i| train.terrains[i].id).collect(),
                )
            })
            .collect();
        let parent_ids: Vec<i64> = parents.iter().map(|p| p.0).collect();
        // The id is the store's; check the rest of the invariants first.
        let next_id = self.view.species.iter().map(|s| s.id).max().unwrap_or(0) + 1;
        self.view
            .dag
            .check_insert(next_id, &parent_ids)
            .map_err(|e| e.to_string())?;
        let new = NewSpecies {
            generation: train.generation,
            blob: blob.to_string(),
            niche: train.terrains.iter().map(|t| t.id).collect(),
            provenance: Provenance {
                schedule: job_file.schedule,
                budget: job_file.budget,
                iterations,
                env_steps,
                train_s,
                worker: worker.to_string(),
                log: log.map(str::to_string),
            },
            parents,
        };
        let id = self
            .store
            .complete_train(job, attempt, worker, &new, scores)
            .map_err(|e| format!("{e:#}"))?;
        Ok(match id {
            Some(id) => format!(
                "job {job}: species s{id} (generation {}, parents {parent_ids:?}) joined the pedigree after {iterations} iterations",
                train.generation
            ),
            None => format!("job {job}: duplicate result ignored"),
        })
    }

    fn accept_evaluated(
        &mut self,
        job: i64,
        attempt: u32,
        worker: &str,
        eval: &EvalSpec,
        scores: &[msg::Score],
    ) -> Result<String, String> {
        let ids: Vec<i64> = eval.species.iter().map(|s| s.id).collect();
        check_scores(&ids, eval, scores)?;
        self.store
            .complete_eval(job, attempt, worker, scores)
            .map_err(|e| format!("{e:#}"))?;
        self.reload().map_err(|e| format!("{e:#}"))?;
        self.settle(eval).map_err(|e| format!("{e:#}"))?;
        Ok(format!("job {job}: {} scores in", scores.len()))
    }

    /// A worker's liveliness token appeared.
    pub fn worker_up(&mut self, id: &str) {
        self.alive.insert(id.to_string());
    }

    /// A worker's liveliness token vanished: its leases are released.
    pub fn worker_down(&mut self, id: &str) -> Result<()> {
        self.alive.remove(id);
        self.release_where(|l| l.worker == id, &format!("worker {id} vanished"))
    }

    fn release_where(&mut self, pred: impl Fn(&store::LeaseRow) -> bool, why: &str) -> Result<()> {
        let victims: Vec<(i64, u32, String)> = self
            .view
            .jobs
            .iter()
            .filter(|j| j.state == JobState::Leased)
            .filter_map(|j| j.lease.as_ref().map(|l| (j.id, l)))
            .filter(|(_, l)| pred(l))
            .map(|(id, l)| (id, l.attempt, l.worker.clone()))
            .collect();
        if victims.is_empty() {
            return Ok(());
        }
        for (job, attempt, worker) in victims {
            let state = self
                .store
                .fail_attempt(job, attempt, why, self.cfg.jobs.max_attempts)?;
            self.store.event(&format!(
                "job {job} attempt {attempt} ({worker}) released: {why}; {}",
                match state {
                    Some(JobState::Failed) => "failed for good",
                    _ => "queued again",
                }
            ))?;
        }
        self.reload()?;
        self.plan()
    }

    /// Once a second: expire leases without progress, and (after the
    /// start-up grace) release leases of workers not seen alive.
    pub fn tick(&mut self) -> Result<()> {
        let now = self.store.now();
        let lease_s = self.cfg.jobs.lease_s;
        self.release_where(
            |l| now - l.last_seen > lease_s,
            &format!("no progress for {lease_s} s"),
        )?;
        if now >= self.grace_until {
            let alive = self.alive.clone();
            self.release_where(
                |l| !alive.contains(&l.worker),
                "its worker is not alive (not seen since the manager started)",
            )?;
        }
        Ok(())
    }

    /// Workers currently alive.
    pub fn alive(&self) -> usize {
        self.alive.len()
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

fn spec_eval(spec: EvalSpec) -> JobSpec {
    JobSpec::Evaluate(spec)
}

/// Every (species, terrain) of `eval` must be scored exactly once, and
/// nothing else.
fn check_scores(species: &[i64], eval: &EvalSpec, scores: &[msg::Score]) -> Result<(), String> {
    let mut want: HashSet<(i64, i64)> = HashSet::new();
    for &s in species {
        for t in &eval.terrains {
            want.insert((s, t.id));
        }
    }
    for s in scores {
        if !want.remove(&(s.species, s.terrain)) {
            return Err(format!(
                "score of species {} on terrain {} was not asked for (or came twice)",
                s.species, s.terrain
            ));
        }
    }
    if let Some((s, t)) = want.iter().next() {
        return Err(format!(
            "the scores lack species {s} on terrain {t} ({} missing)",
            want.len()
        ));
    }
    Ok(())
}

/// Runs `pedigree manager` until the run is complete and its workers have
/// gone (or `stop` is raised). Returns the run folder if the run is
/// complete: its report is the caller's (`pedigree-report`).
pub fn run(opts: &ManagerOptions, stop: Arc<AtomicBool>) -> Result<Option<PathBuf>> {
    let sweep = if opts.sweep {
        Some(crate::sweep::SweepConfig::from_file(&opts.config)?)
    } else {
        None
    };
    let cfg = match &sweep {
        Some(s) => s
            .evolve_config()
            .with_context(|| format!("{}: as a run of the manager", opts.config.display()))?,
        None => EvolveConfig::from_file(&opts.config)?,
    };
    let dir = run_dir(&opts.out, &cfg);
    let listen = opts
        .listen
        .clone()
        .unwrap_or_else(|| cfg.control.listen.clone());
    let zcfg = control::session_config(cfg.control.zenoh_config.as_deref(), Some(&listen), None)?;
    let mut manager = match &sweep {
        Some(s) => Manager::open_with(cfg.clone(), &dir, s.setup()?)?,
        None => Manager::open(cfg.clone(), &dir)?,
    };
    eprintln!(
        "manager: run {} in {}, listening on {listen}",
        cfg.name,
        dir.display()
    );
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(serve(&mut manager, &cfg.name, zcfg, &listen, stop))?;
    Ok(manager.is_complete().then_some(dir))
}

async fn serve(
    m: &mut Manager,
    run: &str,
    zcfg: zenoh::Config,
    listen: &str,
    stop: Arc<AtomicBool>,
) -> Result<()> {
    let keys = Keys::new(run);
    let session = control::open(zcfg, &format!("manager on {listen}")).await?;
    let z = |e: zenoh::Error| anyhow!("zenoh: {e}");
    let claim = session.declare_queryable(keys.claim()).await.map_err(z)?;
    let report = session.declare_queryable(keys.report()).await.map_err(z)?;
    let upload = session.declare_queryable(keys.upload()).await.map_err(z)?;
    let blobs = session.declare_queryable(keys.blobs()).await.map_err(z)?;
    let progress = session
        .declare_subscriber(keys.all_progress())
        .await
        .map_err(z)?;
    let workers = session
        .liveliness()
        .declare_subscriber(keys.workers())
        .history(true)
        .await
        .map_err(z)?;
    // Declared last: workers wait for it, so everything above is ready.
    let _token = session
        .liveliness()
        .declare_token(keys.manager())
        .await
        .map_err(z)?;
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    let mut complete_since: Option<Instant> = None;
    let worker_prefix = format!("{}/", keys.worker(""));
    let worker_prefix = worker_prefix.trim_end_matches('/').to_string() + "/";
    loop {
        if stop.load(Ordering::Relaxed) {
            eprintln!("manager: stopping (signal); the store holds the run");
            break;
        }
        if m.is_complete() {
            let since = *complete_since.get_or_insert_with(Instant::now);
            // Linger so every worker (even one still connecting) hears
            // `Done`, but not forever.
            let quiet = m.alive() == 0 && since.elapsed() > Duration::from_secs(3);
            if quiet || since.elapsed() > Duration::from_secs(30) {
                break;
            }
        }
        tokio::select! {
            q = claim.recv_async() => {
                let Ok(q) = q else { break };
                let reply = match decode_query::<ClaimRequest>(&q, MAX_CONTROL_BYTES) {
                    Ok(req) => m.claim(&req)?,
                    Err(e) => { m.dropped(&e); continue; }
                };
                let _ = q.reply(q.key_expr().clone(), msg::encode(&reply)).await;
            }
            q = report.recv_async() => {
                let Ok(q) = q else { break };
                let ack = match decode_query::<JobReport>(&q, MAX_CONTROL_BYTES) {
                    Ok(r) => m.report(&r)?,
                    Err(e) => { m.dropped(&e); continue; }
                };
                let _ = q.reply(q.key_expr().clone(), msg::encode(&ack)).await;
            }
            q = upload.recv_async() => {
                let Ok(q) = q else { break };
                let ack = match decode_query::<Upload>(&q, MAX_BLOB_BYTES) {
                    Ok(u) => m.upload(&u),
                    Err(e) => { m.dropped(&e); continue; }
                };
                let _ = q.reply(q.key_expr().clone(), msg::encode(&ack)).await;
            }
            q = blobs.recv_async() => {
                let Ok(q) = q else { break };
                let sha = q.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
                let reply = m.blob(&sha);
                let _ = q.reply(q.key_expr().clone(), msg::encode(&reply)).await;
            }
            s = progress.recv_async() => {
                let Ok(s) = s else { break };
                match msg::decode::<Progress>(&s.payload().to_bytes(), MAX_CONTROL_BYTES) {
                    Ok(p) => m.progress(&p)?,
                    Err(e) => m.dropped(&e.into()),
                }
            }
            s = workers.recv_async() => {
                let Ok(s) = s else { break };
                let id = s.key_expr().as_str().strip_prefix(&worker_prefix).unwrap_or("").to_string();
                match s.kind() {
                    zenoh::sample::SampleKind::Put => m.worker_up(&id),
                    zenoh::sample::SampleKind::Delete => m.worker_down(&id)?,
                }
            }
            _ = tick.tick() => m.tick()?,
        }
    }
    drop(_token);
    session.close().await.map_err(z)?;
    Ok(())
}

fn decode_query<T: serde::de::DeserializeOwned>(
    q: &zenoh::query::Query,
    limit: usize,
) -> Result<T> {
    let bytes = q
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    msg::decode(&bytes, limit).map_err(|e| anyhow!("query on {}: {e}", q.key_expr()))
}

impl Manager {
    fn dropped(&mut self, e: &anyhow::Error) {
        self.malformed += 1;
        eprintln!(
            "manager: dropped a message ({} so far): {e:#}",
            self.malformed
        );
        let _ = self
            .store
            .set_meta("malformed", &self.malformed.to_string());
    }
}

#[cfg(test)]
mod tests {
    //! The manager's lease, fencing and retry rules, driven directly with a
    //! manual clock: no processes, no zenoh, milliseconds.
    use super::*;
    use crate::msg::{ClaimReply, ClaimRequest, JobReport, Outcome, Progress};
    use crate::store::ManualClock;

    /// The smallest evolution, with a short lease and two attempts a job.
    fn config() -> EvolveConfig {
        let text = format!(
            "{}\n[jobs]\nlease_s = 60\nmax_attempts = 2\n",
            crate::config::tests::MINIMAL
        );
        EvolveConfig::from_toml_str(&text, Path::new("unit.toml")).unwrap()
    }

    struct Fixture {
        _dir: tempfile::TempDir,
        clock: Arc<ManualClock>,
        m: Manager,
    }

    fn fixture() -> Fixture {
        let dir = tempfile::tempdir().unwrap();
        let cfg = config();
        let clock = Arc::new(ManualClock::new(1_000_000.0));
        let m = Manager::open_with_clock(
            cfg,
            dir.path(),
            RunSetup {
                policy: Box::new(DefaultPolicy),
                extra_config: None,
                imports: Vec::new(),
            },
            clock.clone(),
        )
        .unwrap();
        Fixture {
            _dir: dir,
            clock,
            m,
        }
    }

    fn claim(m: &mut Manager, worker: &str) -> Lease {
        let reply = m
            .claim(&ClaimRequest {
                worker: worker.into(),
                host: "test".into(),
            })
            .unwrap();
        match reply {
            ClaimReply::Job { lease, .. } => lease,
            other => panic!("{worker} got no job: {other:?}"),
        }
    }

    fn progress(m: &mut Manager, worker: &str, lease: &Lease) {
        m.progress(&Progress {
            worker: worker.into(),
            job: lease.job,
            attempt: lease.attempt,
            phase: "train".into(),
            iteration: 1,
            iterations: 3,
            steps_per_s: 100.0,
        })
        .unwrap();
    }

    fn failed(worker: &str, lease: &Lease) -> JobReport {
        JobReport {
            worker: worker.into(),
            lease: lease.clone(),
            outcome: Outcome::Failed {
                reason: format!("{worker} broke"),
            },
        }
    }

    fn job(m: &Manager, id: i64) -> Job {
        m.store
            .jobs()
            .unwrap()
            .into_iter()
            .find(|j| j.id == id)
            .unwrap()
    }

    #[test]
    fn a_lease_without_progress_expires_and_the_job_goes_to_the_next_worker() {
        let Fixture { clock, mut m, .. } = fixture();
        let first = claim(&mut m, "w1");
        assert_eq!(first.attempt, 1);
        clock.advance(59.0);
        m.tick().unwrap();
        assert_eq!(job(&m, first.job).state, JobState::Leased, "not yet");
        clock.advance(2.0);
        m.tick().unwrap();
        assert_eq!(job(&m, first.job).state, JobState::Queued);
        let second = claim(&mut m, "w2");
        assert_eq!((second.job, second.attempt), (first.job, 2));
    }

    #[test]
    fn progress_keeps_a_lease_alive() {
        let Fixture { clock, mut m, .. } = fixture();
        let lease = claim(&mut m, "w1");
        for _ in 0..5 {
            clock.advance(50.0);
            progress(&mut m, "w1", &lease);
            m.tick().unwrap();
        }
        assert_eq!(job(&m, lease.job).state, JobState::Leased);
        assert_eq!(job(&m, lease.job).attempt, 1);
    }

    #[test]
    fn a_late_result_of_an_expired_lease_is_fenced_off() {
        let Fixture { clock, mut m, .. } = fixture();
        let old = claim(&mut m, "w1");
        clock.advance(61.0);
        m.tick().unwrap();
        let new = claim(&mut m, "w2");
        assert_eq!(new.job, old.job);
        let ack = m.report(&failed("w1", &old)).unwrap();
        assert!(matches!(ack, Ack::Refused(_)), "{ack:?}");
        // The current holder's lease is untouched by the stale report, and
        // only the expiry counts as a failed attempt.
        let j = job(&m, new.job);
        assert_eq!((j.state, j.attempt), (JobState::Leased, 2));
        assert_eq!(j.failures, ["attempt 1: no progress for 60 s"]);
    }

    #[test]
    fn a_job_is_retried_until_max_attempts_then_failed_with_every_reason() {
        let Fixture { mut m, .. } = fixture();
        let a1 = claim(&mut m, "w1");
        assert_eq!(m.report(&failed("w1", &a1)).unwrap(), Ack::Accepted);
        assert_eq!(job(&m, a1.job).state, JobState::Queued, "one retry left");
        let a2 = claim(&mut m, "w2");
        assert_eq!((a2.job, a2.attempt), (a1.job, 2));
        assert_eq!(m.report(&failed("w2", &a2)).unwrap(), Ack::Accepted);
        let j = job(&m, a1.job);
        assert_eq!(j.state, JobState::Failed);
        assert_eq!(j.failures.len(), 2, "{:?}", j.failures);
        assert!(j.failures.iter().any(|f| f.contains("w1 broke")));
        assert!(j.failures.iter().any(|f| f.contains("w2 broke")));
        // A report for a job that failed for good is refused, not counted.
        let ack = m.report(&failed("w2", &a2)).unwrap();
        assert!(
            matches!(&ack, Ack::Refused(why) if why.contains("failed for good")),
            "{ack:?}"
        );
        assert_eq!(job(&m, a1.job).failures.len(), 2);
    }

    #[test]
    fn a_worker_that_goes_away_or_asks_again_gives_its_lease_back() {
        let Fixture { mut m, .. } = fixture();
        let held = claim(&mut m, "w1");
        m.worker_down("w1").unwrap();
        let j = job(&m, held.job);
        assert_eq!((j.state, j.failures.len()), (JobState::Queued, 1), "{j:?}");
        // Restarted, w1 asks for work: the lease it held before is not its
        // any more (each release counts as a failed attempt).
        let again = claim(&mut m, "w1");
        let fresh = claim(&mut m, "w1");
        let j = job(&m, again.job);
        assert_ne!(j.state, JobState::Leased);
        assert!(
            j.failures
                .last()
                .is_some_and(|f| f.contains("asked for a new job")),
            "{:?}",
            j.failures
        );
        assert_eq!(job(&m, fresh.job).state, JobState::Leased);
    }

    #[test]
    fn leases_of_workers_never_seen_alive_are_kept_through_the_start_up_grace() {
        let Fixture { clock, mut m, .. } = fixture();
        let lease = claim(&mut m, "w1");
        // As if the manager restarted: w1 is not (yet) known alive.
        m.alive.clear();
        clock.advance(4.0);
        m.tick().unwrap();
        assert_eq!(job(&m, lease.job).state, JobState::Leased, "in grace");
        clock.advance(2.0);
        progress(&mut m, "w1", &lease);
        m.alive.clear();
        m.tick().unwrap();
        assert_eq!(job(&m, lease.job).state, JobState::Queued, "grace over");
    }
}
