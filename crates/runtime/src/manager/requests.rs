//! The workers' requests: claims, progress, uploads, blob fetches, reports,
//! liveliness; and the lease clock.

use super::*;

/// How often [`Manager::tick`] is called, s.
pub const TICK_S: f64 = 1.0;

/// A tick this much later than due (or half a lease, if less) means the
/// manager itself did not run, s.
const STALL_S: f64 = 2.0;

/// How [`Manager::release_where`] ends a lease.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Release {
    /// Counted as a failed attempt of its job.
    Failed,
    /// Given back uncounted: for leases whose fate this manager cannot know.
    GivenBack,
}

impl Manager {
    /// A worker asks for a job.
    pub fn claim(&mut self, req: &ClaimRequest) -> Result<ClaimReply> {
        self.alive.insert((req.worker.clone(), req.session.clone()));
        if self.complete {
            return Ok(ClaimReply::Done);
        }
        // A worker asking for work holds none: a lease still held by its
        // session is one it lost track of. Another session's lease under
        // the same id is that session's, live or not (a dead one's ends
        // with its token).
        self.release_where(
            |l| l.worker == req.worker && l.session == req.session,
            "its worker asked for a new job while holding it",
            Release::Failed,
        )?;
        if self.complete {
            return Ok(ClaimReply::Done);
        }
        let has_gpu = req.resources.cuda_devices > 0;
        match self.store.grant_next(&req.worker, &req.session, |spec| {
            has_gpu || !spec.needs_gpu()
        })? {
            Some((job, attempt, key, spec)) => {
                self.store.event(&format!(
                    "job {job} ({}) leased to {} on {}, {} (attempt {attempt})",
                    spec.kind(),
                    req.worker,
                    req.host,
                    req.resources
                ))?;
                self.reload_job(job)?;
                Ok(ClaimReply::Job {
                    lease: Lease {
                        job,
                        attempt,
                        lease_s: self.cfg.jobs.lease_s,
                        key,
                    },
                    spec: Box::new(spec),
                })
            }
            None => {
                // Say once per worker why a CUDA job is not given to it.
                let waiting_gpu_job = self
                    .view
                    .jobs
                    .iter()
                    .find(|j| j.state == JobState::Queued && j.spec.needs_gpu());
                if let Some(j) = waiting_gpu_job {
                    if !has_gpu && self.told_no_gpu.insert(req.worker.clone()) {
                        self.store.event(&format!(
                            "job {} needs a CUDA learner (jobs.learner_device = \"cuda\") and worker {} on {} has none ({}); it waits for a worker with a GPU (--worker-gpus with --slurm), or set jobs.learner_device = \"auto\"",
                            j.id, req.worker, req.host, req.resources
                        ))?;
                    }
                }
                Ok(ClaimReply::Wait { retry_s: 1.0 })
            }
        }
    }

    /// A worker's progress refreshes its lease, when it carries the
    /// lease's key.
    pub fn progress(&mut self, p: &Progress) -> Result<()> {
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
                // As the store keeps it: without the lease's key.
                l.progress = Some(Progress {
                    lease_key: 0,
                    ..p.clone()
                });
                // Only the holder knows the key: its session is alive.
                self.alive.insert((l.worker.clone(), l.session.clone()));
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
        let (job, attempt, worker) = (r.lease.job, r.lease.attempt, r.worker.as_str());
        let fence = self.store.fence(job, attempt, worker, r.lease.key)?;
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
            self.reload_job(job)?;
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
                    eval_s,
                    log,
                    scores,
                    along,
                },
                JobSpec::Train { train, eval },
            ) => self.accept_trained(
                job,
                attempt,
                worker,
                train,
                eval,
                (blob, log.as_deref()),
                (*iterations, *env_steps, *train_s, *eval_s),
                (scores, along),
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
        match &r.outcome {
            // A species and its scores, or nothing.
            Outcome::Trained { .. } => self.reload_new_species()?,
            Outcome::Failed { .. } => {}
            // Scores of older species, and candidates settled.
            _ => self.reload_records()?,
        }
        self.reload_job(job)?;
        self.plan()?;
        Ok(ack)
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn accept_trained(
        &mut self,
        job: JobId,
        attempt: u32,
        worker: &str,
        train: &TrainSpec,
        eval: &EvalSpec,
        (blob, log): (&str, Option<&str>),
        (iterations, env_steps, train_s, eval_s): (u64, u64, f64, f64),
        (scores, along): (&[job::Score], &[job::AlongPoint]),
    ) -> Result<String, String> {
        if let Err(e) = self.blobs.get(blob) {
            return Err(format!("its checkpoint was not uploaded intact: {e}"));
        }
        if let Some(log) = log {
            if let Err(e) = self.blobs.get(log) {
                return Err(format!("its training log was not uploaded intact: {e}"));
            }
        }
        check_scores(&[SpeciesId::PRODUCT], eval, scores)?;
        check_along(train, eval, iterations, along)?;
        let job_file = toml::from_str::<pedigree_proto::TrainConfig>(&train.job_toml)
            .map_err(|e| format!("job file: {e}"))?;
        let parents: Vec<(SpeciesId, Vec<TerrainId>)> = train
            .parents
            .iter()
            .map(|p| {
                (
                    p.species.id,
                    p.terrains.iter().map(|&i| train.terrains[i].id).collect(),
                )
            })
            .collect();
        let parent_ids: Vec<SpeciesId> = parents.iter().map(|p| p.0).collect();
        // The id is the store's; check the rest of the invariants first.
        let next_id = SpeciesId(self.view.species.iter().map(|s| s.id.0).max().unwrap_or(0) + 1);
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
                eval_s,
                worker: worker.to_string(),
                log: log.map(str::to_string),
                along: along.to_vec(),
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

    pub(super) fn accept_evaluated(
        &mut self,
        job: JobId,
        attempt: u32,
        worker: &str,
        eval: &EvalSpec,
        scores: &[job::Score],
    ) -> Result<String, String> {
        let ids: Vec<SpeciesId> = eval.species.iter().map(|s| s.id).collect();
        check_scores(&ids, eval, scores)?;
        self.store
            .complete_eval(job, attempt, worker, scores)
            .map_err(|e| format!("{e:#}"))?;
        self.reload_records()
            .and_then(|_| self.reload_job(job))
            .map_err(|e| format!("{e:#}"))?;
        self.settle(eval).map_err(|e| format!("{e:#}"))?;
        Ok(format!("job {job}: {} scores in", scores.len()))
    }

    /// A worker's liveliness token (`worker/<id>/<session>/<incarnation>`)
    /// appeared.
    pub fn worker_up(&mut self, id: &str, session: &str, incarnation: &str) {
        let pair = (id.to_string(), session.to_string());
        self.tokens
            .entry(pair.clone())
            .or_default()
            .insert(incarnation.to_string());
        self.alive.insert(pair);
    }

    /// A worker's liveliness token vanished. When it was that session's
    /// last, the leases of that session are released (not those of another
    /// session under the same id); a worker that reopened its zenoh
    /// session still holds the next incarnation's token.
    pub fn worker_down(&mut self, id: &str, session: &str, incarnation: &str) -> Result<()> {
        let pair = (id.to_string(), session.to_string());
        if let Some(up) = self.tokens.get_mut(&pair) {
            up.remove(incarnation);
            if !up.is_empty() {
                return Ok(());
            }
            self.tokens.remove(&pair);
        }
        self.alive.remove(&pair);
        self.release_where(
            |l| l.worker == id && l.session == session,
            &format!("worker {id} vanished"),
            Release::Failed,
        )
    }

    /// Releases every live lease that `pred` picks, ending each as `how`
    /// says.
    pub(super) fn release_where(
        &mut self,
        pred: impl Fn(&LeaseRow) -> bool,
        why: &str,
        how: Release,
    ) -> Result<()> {
        let victims: Vec<(JobId, u32, String)> = self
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
        let ids: Vec<JobId> = victims.iter().map(|v| v.0).collect();
        for (job, attempt, worker) in victims {
            let outcome = if how == Release::Failed {
                match self
                    .store
                    .fail_attempt(job, attempt, why, self.cfg.jobs.max_attempts)?
                {
                    Some(JobState::Failed) => "failed for good",
                    _ => "queued again",
                }
            } else if self.store.release_attempt(job, attempt)? {
                "queued again, not counted as a failed attempt"
            } else {
                continue;
            };
            self.store.event(&format!(
                "job {job} attempt {attempt} ({worker}) released: {why}; {outcome}"
            ))?;
        }
        for id in ids {
            self.reload_job(id)?;
        }
        self.plan()
    }

    /// Once a second: expire leases without progress, and (after the
    /// start-up grace) release leases of workers not seen alive.
    pub fn tick(&mut self) -> Result<()> {
        let now = Instant::now();
        let not_run_s = self
            .last_tick
            .replace(now)
            .map_or(0.0, |t| now.duration_since(t).as_secs_f64() - TICK_S);
        self.tick_after(not_run_s)
    }

    /// [`Manager::tick`], `not_run_s` seconds later than the tick before
    /// was due to follow it. A manager that did not run (frozen, starved
    /// of CPU, its host suspended) saw no progress for that long because
    /// it looked at none: the leases' clocks move on by as much first, so
    /// the jobs are not failed for the manager's own stall.
    pub(super) fn tick_after(&mut self, not_run_s: f64) -> Result<()> {
        let lease_s = self.cfg.jobs.lease_s;
        if not_run_s > STALL_S.min(0.5 * lease_s) {
            self.store.shift_leases(not_run_s)?;
            self.store.event(&format!(
                "the manager did not run for {not_run_s:.1} s; the leases' clocks moved on by as much"
            ))?;
            self.reload_jobs()?;
        }
        let now = self.store.now();
        // Only a session this manager has seen alive is failed for no
        // progress: one not seen since a restart may still be reconnecting,
        // and the grace rule below gives it back uncounted if it never does.
        let alive = self.alive.clone();
        self.release_where(
            |l| {
                now - l.last_seen > lease_s
                    && alive.contains(&(l.worker.clone(), l.session.clone()))
            },
            &format!("no progress for {lease_s} s"),
            Release::Failed,
        )?;
        if now >= self.grace_until {
            // Leases held when this manager started whose session never
            // came back: what became of them while no manager was up is
            // unknown (a killed host, a full disk that stopped both), so
            // they are not held against the job.
            self.release_where(
                |l| !alive.contains(&(l.worker.clone(), l.session.clone())),
                "its worker is not alive (not seen since the manager started)",
                Release::GivenBack,
            )?;
        }
        self.export_gauges();
        Ok(())
    }

    /// Worker sessions currently alive.
    pub fn alive(&self) -> usize {
        self.alive.len()
    }

    pub(super) fn dropped(&mut self, e: &anyhow::Error) {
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

/// Every (species, terrain) of `eval` must be scored exactly once, and
/// nothing else.
fn check_scores(
    species: &[SpeciesId],
    eval: &EvalSpec,
    scores: &[job::Score],
) -> Result<(), String> {
    let mut want: HashSet<(SpeciesId, TerrainId)> = HashSet::new();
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

/// Checks a train job's scores along the way: no more points than asked,
/// iterations rising and before the last, one finite score per training
/// terrain that was scored.
fn check_along(
    train: &TrainSpec,
    eval: &EvalSpec,
    iterations: u64,
    along: &[job::AlongPoint],
) -> Result<(), String> {
    if along.len() > eval.along.checkpoints {
        return Err(format!(
            "{} checkpoints scored along the way, {} asked for",
            along.len(),
            eval.along.checkpoints
        ));
    }
    let mut want: Vec<TerrainId> = eval
        .terrains
        .iter()
        .map(|t| t.id)
        .filter(|t| train.terrains.iter().any(|x| x.id == *t))
        .collect();
    want.sort();
    let mut previous = None;
    for p in along {
        if previous.is_some_and(|q| p.iteration <= q) || p.iteration >= iterations {
            return Err(format!(
                "checkpoint along the way at iteration {} is out of order (runs of {iterations} iterations, points rising)",
                p.iteration
            ));
        }
        previous = Some(p.iteration);
        let mut got: Vec<TerrainId> = p.scores.iter().map(|s| s.0).collect();
        got.sort();
        if got != want {
            return Err(format!(
                "checkpoint along the way at iteration {}: scores on terrains {got:?}, the training terrains are {want:?}",
                p.iteration
            ));
        }
        if let Some((t, _)) = p
            .scores
            .iter()
            .find(|(_, s)| !(s.d_star.is_finite() && s.lo.is_finite() && s.hi.is_finite()))
        {
            return Err(format!(
                "checkpoint along the way at iteration {}: the score on terrain {t} is not finite",
                p.iteration
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod along_tests {
    use super::*;
    use pedigree_evo::config::{AlongConfig, LearnerDevice};
    use pedigree_proto::{ScoreInterval, TerrainGenome, TerrainKind};

    fn terrain(id: i64) -> TerrainRef {
        TerrainRef {
            id: TerrainId(id),
            genome: TerrainGenome::new(TerrainKind::Flat, 0.0, id as u64),
        }
    }

    /// A child trained on terrains 1 and 2, scored on 1, 2 and 3, with
    /// two checkpoints along the way asked for.
    fn specs() -> (TrainSpec, EvalSpec) {
        let train = TrainSpec {
            name: "c".into(),
            generation: 1,
            terrains: vec![terrain(1), terrain(2)],
            parents: Vec::new(),
            job_toml: String::new(),
            learner_device: LearnerDevice::Cpu,
        };
        let eval = EvalSpec {
            species: Vec::new(),
            terrains: vec![terrain(1), terrain(2), terrain(3)],
            rungs: 2,
            envs_per_rung: 1,
            max_distance: 2.0,
            env_toml: String::new(),
            seed: 0,
            stochastic: false,
            along: AlongConfig {
                checkpoints: 2,
                ..AlongConfig::default()
            },
        };
        (train, eval)
    }

    fn point(iteration: u64, terrains: &[i64], d: f64) -> job::AlongPoint {
        job::AlongPoint {
            iteration,
            env_steps: iteration * 10,
            scores: terrains
                .iter()
                .map(|&t| (TerrainId(t), ScoreInterval::exact(d)))
                .collect(),
        }
    }

    #[test]
    fn points_along_the_way_are_checked_before_they_are_stored() {
        let (train, eval) = specs();
        let ok = [point(100, &[1, 2], 1.0), point(200, &[2, 1], 2.0)];
        assert_eq!(check_along(&train, &eval, 300, &ok), Ok(()));
        assert_eq!(check_along(&train, &eval, 300, &[]), Ok(()));
        let err = |points: &[job::AlongPoint]| check_along(&train, &eval, 300, points).unwrap_err();
        let e = err(&[
            point(100, &[1, 2], 1.0),
            point(200, &[1, 2], 1.0),
            point(250, &[1, 2], 1.0),
        ]);
        assert!(
            e.contains("3 checkpoints") && e.contains("2 asked for"),
            "{e}"
        );
        let e = err(&[point(200, &[1, 2], 1.0), point(100, &[1, 2], 1.0)]);
        assert!(e.contains("out of order"), "{e}");
        let e = err(&[point(300, &[1, 2], 1.0)]);
        assert!(e.contains("out of order"), "{e}");
        // Terrain 3 was scored at the end, but not trained on.
        let e = err(&[point(100, &[1, 2, 3], 1.0)]);
        assert!(e.contains("training terrains"), "{e}");
        let e = err(&[point(100, &[1], 1.0)]);
        assert!(e.contains("training terrains"), "{e}");
        let e = err(&[point(100, &[1, 2], f64::NAN)]);
        assert!(e.contains("not finite"), "{e}");
    }
}
