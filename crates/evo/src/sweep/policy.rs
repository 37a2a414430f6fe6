//! The sweep's selection policy: parents first (trained as specialists
//! unless given as checkpoints), their missing scores, then every child run
//! of every arm and seed whose parents exist.

use std::collections::{BTreeMap, HashMap};

use pedigree_proto::TerrainGenome;

use super::*;
use crate::ids::{JobId, SpeciesId, TerrainId};
use crate::job::JobSpec;
use crate::records::{JobState, Species};
use crate::selection::{Action, RunPlan, SelectionPolicy, State};

/// The jobs and species of a run by the job's name.
pub struct Named<'a> {
    jobs: HashMap<&'a str, (JobId, JobState)>,
    species_of_job: HashMap<JobId, &'a Species>,
}

impl<'a> Named<'a> {
    /// Indexes `state`.
    pub fn new(jobs: &'a [crate::records::Job], species: &'a [Species]) -> Named<'a> {
        let mut by_name = HashMap::new();
        for j in jobs {
            if let JobSpec::Train { train, .. } = &j.spec {
                // A later job of the same name (none is made) would win.
                by_name.insert(train.name.as_str(), (j.id, j.state));
            }
        }
        Named {
            jobs: by_name,
            species_of_job: species.iter().map(|s| (s.job, s)).collect(),
        }
    }

    /// Whether a job of this name was ever made.
    pub fn tried(&self, name: &str) -> bool {
        self.jobs.contains_key(name)
    }

    /// The job's state.
    pub fn state(&self, name: &str) -> Option<JobState> {
        self.jobs.get(name).map(|j| j.1)
    }

    /// The species the run of this name made.
    pub fn species(&self, name: &str) -> Option<&'a Species> {
        self.jobs
            .get(name)
            .and_then(|(job, _)| self.species_of_job.get(job).copied())
    }
}

/// Plans a sweep's runs: parents first, their missing scores, then every
/// child whose parents exist.
pub struct SweepPolicy {
    cfg: SweepConfig,
}

impl SweepPolicy {
    /// The policy of `cfg`'s sweep.
    pub fn new(cfg: SweepConfig) -> SweepPolicy {
        SweepPolicy { cfg }
    }

    fn terrain_ids(state: &State, genomes: &[TerrainGenome]) -> Vec<TerrainId> {
        genomes
            .iter()
            .filter_map(|g| state.terrains.iter().find(|t| t.genome == *g).map(|t| t.id))
            .collect()
    }
}

impl SelectionPolicy for SweepPolicy {
    fn next(&mut self, state: &State) -> Option<Action> {
        let cfg = &self.cfg;
        let named = Named::new(state.jobs, state.species);
        let parents = cfg.parents();
        let all: Vec<TerrainId> = state.active().map(|t| t.id).collect();
        for p in &parents {
            if p.config.checkpoint.is_none() && !named.tried(&p.name) {
                let terrains = Self::terrain_ids(state, &p.config.terrains);
                return Some(Action::Run(RunPlan {
                    name: p.name.clone(),
                    terrains,
                    parents: Vec::new(),
                    generation: 0,
                    seed: p.seed,
                    kind: TrainKindConfig {
                        schedule: BlendSchedule::Constant { weight: 0.0 },
                        budget: cfg.specialist.clone(),
                    },
                    init_from: None,
                    eval_terrains: all,
                }));
            }
        }
        // Parents scored on every terrain (a given checkpoint has no scores).
        let mut evaluated: BTreeMap<(SpeciesId, TerrainId), ()> = BTreeMap::new();
        for j in state.jobs {
            if let JobSpec::Evaluate(e) = &j.spec {
                for s in &e.species {
                    for t in &e.terrains {
                        evaluated.insert((s.id, t.id), ());
                    }
                }
            }
        }
        for p in &parents {
            let Some(s) = named.species(&p.name) else {
                continue;
            };
            for &t in &all {
                if !state.scores.contains_key(&(s.id, t)) && !evaluated.contains_key(&(s.id, t)) {
                    return Some(Action::Evaluate {
                        species: vec![s.id],
                        terrain: t,
                    });
                }
            }
        }
        for run in cfg.runs() {
            if named.tried(&run.name) {
                continue;
            }
            let family = &cfg.families[run.family];
            let ids: Vec<Option<&Species>> = (0..2)
                .map(|k| named.species(&parents[cfg.parent_of(run.family, k)].name))
                .collect();
            let (Some(a), Some(b)) = (ids[0], ids[1]) else {
                continue;
            };
            let genomes = cfg.family_terrains(run.family);
            let terrains = Self::terrain_ids(state, &genomes);
            let routed: Vec<(SpeciesId, Vec<TerrainId>)> = [a, b]
                .iter()
                .zip(&family.parents)
                .map(|(s, p)| (s.id, Self::terrain_ids(state, &p.terrains)))
                .collect();
            let init_from = match run.arm.variant {
                Variant::PureRlFrom(k) => Some(routed[k].0),
                _ => None,
            };
            return Some(Action::Run(RunPlan {
                name: run.name.clone(),
                terrains: terrains.clone(),
                parents: routed,
                generation: 1,
                seed: run.seed,
                kind: TrainKindConfig {
                    schedule: run.arm.schedule,
                    budget: cfg.child_budget(terrains.len()),
                },
                init_from,
                eval_terrains: terrains,
            }));
        }
        None
    }
}
