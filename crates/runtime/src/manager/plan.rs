//! Planning: the policy's next jobs queued, terrains mutated and settled.

use super::*;

impl Manager {
    pub(super) fn eval_spec(
        &self,
        species: Vec<SpeciesRef>,
        terrains: Vec<TerrainRef>,
    ) -> Result<EvalSpec> {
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
            along: e.along,
        })
    }

    pub(super) fn train_job(
        &self,
        terrains: Vec<TerrainId>,
        parents: Vec<(SpeciesId, Vec<TerrainId>)>,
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
    pub(super) fn run_job(&self, plan: &RunPlan) -> Result<JobSpec> {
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
            job.init_from = Some(CheckpointRef::Blob {
                blob: self.species_ref(from)?.blob,
            });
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
                learner_device: self.cfg.jobs.learner_device,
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
            let queued = match action {
                Action::Specialist { terrain } => {
                    let spec = self.train_job(vec![terrain], Vec::new(), 0)?;
                    let id = self.store.insert_job(&spec)?;
                    self.store
                        .event(&format!("job {id}: specialist on terrain {terrain}"))?;
                    id
                }
                Action::Breed {
                    parents,
                    generation,
                    routing,
                } => {
                    let mut union: Vec<TerrainId> = parents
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
                    id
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
                    id
                }
                Action::Mutate { terrain } => {
                    self.propose_mutants(terrain)?;
                    // New candidate terrains as well as their job.
                    self.reload()?;
                    continue;
                }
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
                    id
                }
            };
            // The other actions queued a job and changed nothing else.
            self.reload_job(queued)?;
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

    pub(super) fn propose_mutants(&mut self, terrain: TerrainId) -> Result<()> {
        let source = self.terrain_ref(terrain)?;
        let existing: Vec<_> = self.view.terrains.iter().map(|t| t.genome).collect();
        let mut candidates = Vec::new();
        for _ in 0..self.cfg.pool.candidates * 10 {
            if candidates.len() == self.cfg.pool.candidates {
                break;
            }
            let g = source.genome.mutate(
                &mut self.rng,
                self.cfg.pool.mutation_step,
                self.cfg.pool.mutation_direction,
            );
            if !existing.contains(&g) && !candidates.contains(&g) {
                candidates.push(g);
            }
        }
        // The elites (niche holders) stand for the current population.
        let holders: Vec<SpeciesId> = self.state().niches().keys().copied().collect();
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
    pub(super) fn settle_orphans(&mut self) -> Result<()> {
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
    pub(super) fn settle(&mut self, spec: &EvalSpec) -> Result<bool> {
        let candidates: Vec<TerrainId> = spec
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
        let verdict = pedigree_evo::pool::admit(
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
}

fn spec_eval(spec: EvalSpec) -> JobSpec {
    JobSpec::Evaluate(spec)
}
