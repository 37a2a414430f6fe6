//! The evolutionary MDP: given the state (pedigree, score matrix, terrain
//! pool, jobs in flight), a [`SelectionPolicy`] picks the next job. The
//! niche rules live here too, as plain functions of the state, so the
//! manager only applies their verdicts; the pool's own rules (minimal
//! criterion, novelty, ANNECS) are in [`crate::pool`].

use std::collections::{BTreeMap, BTreeSet};

use crate::config::EvolveConfig;
use crate::dag::Pedigree;
use crate::ids::{SpeciesId, TerrainId};
use crate::job::JobSpec;
use crate::records::{Job, JobState, ScoreMatrix, Species, Terrain, TerrainStatus};

/// Everything a policy may look at.
pub struct State<'a> {
    /// The run's config.
    pub config: &'a EvolveConfig,
    /// The DAG.
    pub dag: &'a Pedigree,
    /// Species by id.
    pub species: &'a [Species],
    /// Every terrain (any status).
    pub terrains: &'a [Terrain],
    /// The score matrix.
    pub scores: &'a ScoreMatrix,
    /// Every job (any state).
    pub jobs: &'a [Job],
}

/// What to do next.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Train a pure-RL specialist on one terrain.
    Specialist {
        /// The terrain.
        terrain: TerrainId,
    },
    /// Breed a child of two parents on the union of their niches; each
    /// terrain is relabelled by the parent named with it.
    Breed {
        /// `(parent, terrains it relabels)`, two entries.
        parents: Vec<(SpeciesId, Vec<TerrainId>)>,
        /// Child generation.
        generation: u32,
        /// How terrains were given to the parents.
        routing: Routing,
    },
    /// Score `species` on `terrain`.
    Evaluate {
        /// The species to score.
        species: Vec<SpeciesId>,
        /// The terrain they are scored on.
        terrain: TerrainId,
    },
    /// Propose mutants of a mastered terrain and evaluate them for the
    /// minimal criterion.
    Mutate {
        /// The mastered terrain.
        terrain: TerrainId,
    },
    /// Train one prescribed run (a sweep's parent or child): its own name,
    /// seed, schedule, budget and evaluation terrains.
    Run(RunPlan),
}

/// One prescribed training run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunPlan {
    /// Job and run name (unique in the run).
    pub name: String,
    /// Training terrains, in env order.
    pub terrains: Vec<TerrainId>,
    /// `(parent, terrains it relabels)`; empty for a specialist.
    pub parents: Vec<(SpeciesId, Vec<TerrainId>)>,
    /// Generation of the product.
    pub generation: u32,
    /// Learner and env seed.
    pub seed: u64,
    /// BC/RL blend and budget.
    pub kind: crate::config::TrainKindConfig,
    /// Start from this species' weights (pure RL from a parent).
    pub init_from: Option<SpeciesId>,
    /// Terrains the product is scored on.
    pub eval_terrains: Vec<TerrainId>,
}

/// Which parent relabels a terrain of a child's union.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Routing {
    /// The parent that scores better on it (the rule, used whenever
    /// some pair is complementary under it).
    BestParent,
    /// The parent that trained on it, when only one did (else the better):
    /// the fallback when one species dominates every other pair, which weak
    /// early specialists often do.
    Specialist,
}

/// Chooses the next job; `None` means nothing to start now (the run is
/// complete when nothing is in flight either).
pub trait SelectionPolicy {
    /// The next action given `state`.
    fn next(&mut self, state: &State) -> Option<Action>;
}

impl State<'_> {
    /// Terrains in the pool.
    pub fn active(&self) -> impl Iterator<Item = &Terrain> {
        self.terrains
            .iter()
            .filter(|t| t.status == TerrainStatus::Active)
    }

    fn open_jobs(&self) -> impl Iterator<Item = &Job> {
        self.jobs
            .iter()
            .filter(|j| matches!(j.state, JobState::Queued | JobState::Leased))
    }

    /// Jobs ever made (including failed ones, so a failing target is not
    /// retried forever).
    fn tried(&self) -> impl Iterator<Item = &Job> {
        self.jobs.iter().filter(|j| j.state != JobState::Done)
    }

    /// Species plus train jobs in flight.
    pub fn species_planned(&self) -> usize {
        self.species.len()
            + self
                .open_jobs()
                .filter(|j| matches!(j.spec, JobSpec::Train { .. }))
                .count()
    }

    /// The niche holders: for every active terrain, the species that scores
    /// best on it, as species → terrains. Ties go to a species trained on
    /// that terrain, then to the older one.
    pub fn niches(&self) -> BTreeMap<SpeciesId, Vec<TerrainId>> {
        let mut out: BTreeMap<SpeciesId, Vec<TerrainId>> = BTreeMap::new();
        for t in self.active() {
            if let Some(id) = best_on(self.species, self.scores, t.id) {
                out.entry(id).or_default().push(t.id);
            }
        }
        out
    }

    /// Pairs (species, active terrain) with no score and no job for it.
    pub fn missing_evaluations(&self) -> BTreeMap<TerrainId, Vec<SpeciesId>> {
        let mut covered: BTreeSet<(SpeciesId, TerrainId)> = BTreeSet::new();
        for j in self.tried() {
            match &j.spec {
                JobSpec::Evaluate(e) => {
                    for s in &e.species {
                        for t in &e.terrains {
                            covered.insert((s.id, t.id));
                        }
                    }
                }
                JobSpec::Train { .. } => {}
            }
        }
        let mut out: BTreeMap<TerrainId, Vec<SpeciesId>> = BTreeMap::new();
        for t in self.active() {
            for s in self.species {
                if !self.scores.contains_key(&(s.id, t.id)) && !covered.contains(&(s.id, t.id)) {
                    out.entry(t.id).or_default().push(s.id);
                }
            }
        }
        out
    }

    fn has_specialist_job(&self, terrain: TerrainId) -> bool {
        let trained = self
            .species
            .iter()
            .any(|s| s.generation == 0 && s.niche == [terrain]);
        trained
            || self.tried().any(|j| match &j.spec {
                JobSpec::Train { train, .. } => {
                    train.parents.is_empty()
                        && train.terrains.len() == 1
                        && train.terrains[0].id == terrain
                }
                _ => false,
            })
    }

    fn breeding_tried(&self, a: SpeciesId, b: SpeciesId) -> bool {
        self.dag.has_child_of(a, b)
            || self.tried().any(|j| match &j.spec {
                JobSpec::Train { train, .. } => {
                    let mut ps: Vec<SpeciesId> =
                        train.parents.iter().map(|p| p.species.id).collect();
                    ps.sort_unstable();
                    ps == [a.min(b), a.max(b)]
                }
                _ => false,
            })
    }

    fn candidates_pending(&self) -> bool {
        self.terrains
            .iter()
            .any(|t| t.status == TerrainStatus::Candidate)
    }

    /// A species' niche for breeding: the active terrains it trained on or
    /// holds (is best on).
    pub fn breeding_niche(
        &self,
        species: &Species,
        held: &BTreeMap<SpeciesId, Vec<TerrainId>>,
    ) -> Vec<TerrainId> {
        let active: BTreeSet<TerrainId> = self.active().map(|t| t.id).collect();
        let mut n: BTreeSet<TerrainId> = species
            .niche
            .iter()
            .copied()
            .filter(|t| active.contains(t))
            .collect();
        n.extend(held.get(&species.id).into_iter().flatten().copied());
        n.into_iter().collect()
    }

    /// The best pair to breed, if any: both parents must be complementary
    /// (each the better of the two on some terrain of the union of their
    /// niches, which the child trains on, each terrain relabelled by the
    /// better parent). Ranked by niche holders among the two, then the size
    /// of the union, then the summed score of the better parent on it.
    pub fn best_pair(&self) -> Option<Action> {
        self.best_pair_by(Routing::BestParent)
            .or_else(|| self.best_pair_by(Routing::Specialist))
    }

    fn best_pair_by(&self, routing: Routing) -> Option<Action> {
        let cfg = self.config;
        let held = self.niches();
        let score = |s: SpeciesId, t: TerrainId| self.scores.get(&(s, t)).map(|e| e.score);
        let mut best: Option<((usize, usize, f64, i64), Action)> = None;
        for (i, a) in self.species.iter().enumerate() {
            for b in &self.species[i + 1..] {
                let generation = a.generation.max(b.generation) + 1;
                if generation > cfg.limits.max_generations || self.breeding_tried(a.id, b.id) {
                    continue;
                }
                let na = self.breeding_niche(a, &held);
                let nb = self.breeding_niche(b, &held);
                if na == nb {
                    continue;
                }
                let union: BTreeSet<TerrainId> = na.iter().chain(&nb).copied().collect();
                // Each terrain goes to the better parent (ties: the one
                // trained on it, then the older).
                let (mut ta, mut tb, mut total) = (Vec::new(), Vec::new(), 0.0);
                let mut complete = true;
                for &t in &union {
                    let (Some(sa), Some(sb)) = (score(a.id, t), score(b.id, t)) else {
                        complete = false;
                        break;
                    };
                    let (ka, kb) = (a.niche.contains(&t), b.niche.contains(&t));
                    let a_wins = match routing {
                        Routing::Specialist if ka != kb => ka,
                        _ => (sa, ka, -a.id.0) > (sb, kb, -b.id.0),
                    };
                    if a_wins {
                        ta.push(t);
                        total += sa;
                    } else {
                        tb.push(t);
                        total += sb;
                    }
                }
                if !complete || ta.is_empty() || tb.is_empty() {
                    continue;
                }
                let holders = [a.id, b.id].iter().filter(|x| held.contains_key(x)).count();
                let key = (holders, union.len(), total, -(a.id.0 + b.id.0));
                if best.as_ref().is_none_or(|(k, _)| key > *k) {
                    best = Some((
                        key,
                        Action::Breed {
                            parents: vec![(a.id, ta), (b.id, tb)],
                            generation,
                            routing,
                        },
                    ));
                }
            }
        }
        best.map(|(_, a)| a)
    }

    /// Terrains admitted by mutation so far.
    pub fn admitted(&self) -> usize {
        self.terrains.iter().filter(|t| t.admitted).count()
    }

    /// Terrains admitted by mutation while the deepest generation was
    /// `generation`.
    pub fn admitted_in(&self, generation: u32) -> usize {
        self.terrains
            .iter()
            .filter(|t| t.admitted && t.generation == generation)
            .count()
    }

    /// The pedigree's deepest generation so far (0 before any species).
    pub fn deepest_generation(&self) -> u32 {
        self.species.iter().map(|s| s.generation).max().unwrap_or(0)
    }
}

/// The default policy, in order of priority:
///
/// 1. a specialist for every gen-0 terrain (and, with
///    `policy.specialists_on_new_terrains`, every admitted one) that has
///    none, while `limits.max_species` allows;
/// 2. the missing cells of the score matrix (every species on every active
///    terrain), one evaluate job per terrain;
/// 3. with the matrix complete: a mutation round when a species has
///    mastered (`pool.master_threshold`) a terrain not yet mutated, one
///    round at a time, up to `limits.max_mutations` admissions (and
///    `limits.max_mutations_per_generation` while the deepest generation
///    stays the same);
/// 4. with the matrix complete: a child of the best complementary pair
///    ([`State::best_pair`]: niche holders first, then the largest union of
///    niches), trained on that union with each terrain relabelled by the
///    parent better on it (or, when one species dominates every pair, by
///    the parent trained on it: [`Routing::Specialist`]); never the same
///    pair twice, up to
///    `limits.max_generations` and `max_species`.
///
/// A child joins the tree whatever its scores; it becomes a parent by
/// holding a niche (being the best on some active terrain).
#[derive(Debug, Default)]
pub struct DefaultPolicy;

impl SelectionPolicy for DefaultPolicy {
    fn next(&mut self, s: &State) -> Option<Action> {
        let cfg = s.config;
        let room = s.species_planned() < cfg.limits.max_species;
        if room {
            for t in s.active() {
                let wants = t.parent.is_none() || cfg.policy.specialists_on_new_terrains;
                if wants && !s.has_specialist_job(t.id) {
                    return Some(Action::Specialist { terrain: t.id });
                }
            }
        }
        if let Some((&terrain, species)) = s.missing_evaluations().iter().next() {
            return Some(Action::Evaluate {
                species: species.clone(),
                terrain,
            });
        }
        // Niches are only meaningful once every open score is in.
        let evaluating = s
            .open_jobs()
            .any(|j| matches!(j.spec, JobSpec::Evaluate(_)));
        if evaluating {
            return None;
        }
        let this_generation = s.admitted_in(s.deepest_generation());
        let generation_room = cfg
            .limits
            .max_mutations_per_generation
            .is_none_or(|n| this_generation < n);
        if !s.candidates_pending() && s.admitted() < cfg.limits.max_mutations && generation_room {
            for t in s.active() {
                if t.mutated {
                    continue;
                }
                let mastered = s.species.iter().any(|sp| {
                    s.scores
                        .get(&(sp.id, t.id))
                        .is_some_and(|e| e.score >= cfg.pool.master_threshold)
                });
                if mastered {
                    return Some(Action::Mutate { terrain: t.id });
                }
            }
        }
        if !room {
            return None;
        }
        s.best_pair()
    }
}

/// The species best on `terrain` (ties: trained on it, then older).
pub fn best_on(species: &[Species], scores: &ScoreMatrix, terrain: TerrainId) -> Option<SpeciesId> {
    species
        .iter()
        .filter_map(|s| {
            scores
                .get(&(s.id, terrain))
                .map(|e| (e.score, s.niche.contains(&terrain), std::cmp::Reverse(s.id)))
        })
        .max_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)))
        .map(|(_, _, id)| id.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{cfg, scores, terrain};
    use crate::ids::{JobId, SpeciesId as S, TerrainId as T};
    use crate::records::Provenance;
    use pedigree_proto::{BlendSchedule, TerrainKind};
    use std::collections::HashMap;

    fn species(id: i64, niche: Vec<i64>) -> Species {
        Species {
            id: S(id),
            name: format!("s{id}"),
            generation: 0,
            blob: String::new(),
            niche: niche.into_iter().map(T).collect(),
            provenance: Provenance {
                schedule: BlendSchedule::Constant { weight: 0.0 },
                budget: Default::default(),
                iterations: 0,
                env_steps: 0,
                train_s: 0.0,
                eval_s: 0.0,
                worker: String::new(),
                log: None,
                along: Vec::new(),
            },
            job: JobId(id),
            created_at: 0.0,
        }
    }

    /// A state with no jobs in flight.
    fn state<'a>(
        config: &'a EvolveConfig,
        dag: &'a Pedigree,
        species: &'a [Species],
        terrains: &'a [Terrain],
        scores: &'a ScoreMatrix,
    ) -> State<'a> {
        State {
            config,
            dag,
            species,
            terrains,
            scores,
            jobs: &[],
        }
    }

    #[test]
    fn mutations_per_generation_leave_the_rest_for_later_generations() {
        let mut c = cfg();
        c.limits.max_mutations = 4;
        // As configs/lifelong.toml: the best species holds a mutant's niche.
        c.policy.specialists_on_new_terrains = false;
        let dag = {
            let mut d = Pedigree::new();
            d.insert(S(1), 0, &[]).unwrap();
            d.insert(S(2), 0, &[]).unwrap();
            d
        };
        // Flat was mastered and mutated in generation 0: t3 admitted.
        let mut ts = vec![
            terrain(1, TerrainKind::Flat, 0.0, TerrainStatus::Active),
            terrain(2, TerrainKind::Rough, 0.5, TerrainStatus::Active),
            terrain(3, TerrainKind::Flat, 0.1, TerrainStatus::Active),
        ];
        ts[0].mutated = true;
        ts[2].parent = Some(T(1));
        ts[2].admitted = true;
        let sp = vec![species(1, vec![1]), species(2, vec![2])];
        // Rough is mastered now (2.5 ≥ 2) and not yet mutated.
        let full = scores(&[
            (1, 1, 2.5),
            (1, 2, 1.0),
            (1, 3, 2.2),
            (2, 1, 0.5),
            (2, 2, 2.5),
            (2, 3, 0.4),
        ]);
        let mut p = DefaultPolicy;
        let st = state(&c, &dag, &sp, &ts, &full);
        assert_eq!(
            p.next(&st),
            Some(Action::Mutate { terrain: T(2) }),
            "no limit: mutate first"
        );
        c.limits.max_mutations_per_generation = Some(1);
        let st = state(&c, &dag, &sp, &ts, &full);
        assert!(
            matches!(p.next(&st), Some(Action::Breed { generation: 1, .. })),
            "generation 0 has had its mutation: breed"
        );
        // A generation-1 child exists: the pool may grow again.
        let mut dag1 = dag.clone();
        dag1.insert(S(3), 1, &[S(1), S(2)]).unwrap();
        let mut sp1 = sp.clone();
        let mut child = species(3, vec![1, 2, 3]);
        child.generation = 1;
        sp1.push(child);
        let mut all = full.clone();
        for t in 1..=3 {
            all.extend(scores(&[(3, t, 1.0)]));
        }
        let st = state(&c, &dag1, &sp1, &ts, &all);
        assert_eq!(p.next(&st), Some(Action::Mutate { terrain: T(2) }));
    }

    #[test]
    fn the_default_policy_goes_specialists_then_scores_then_children() {
        let c = cfg();
        let dag = {
            let mut d = Pedigree::new();
            d.insert(S(1), 0, &[]).unwrap();
            d.insert(S(2), 0, &[]).unwrap();
            d
        };
        let ts = vec![
            terrain(1, TerrainKind::Flat, 0.0, TerrainStatus::Active),
            terrain(2, TerrainKind::Rough, 0.5, TerrainStatus::Active),
        ];
        let none = HashMap::new();
        let empty: Vec<Species> = Vec::new();
        let mut p = DefaultPolicy;
        let no_dag = Pedigree::new();
        let st = state(&c, &no_dag, &empty, &ts, &none);
        assert_eq!(p.next(&st), Some(Action::Specialist { terrain: T(1) }));
        let sp = vec![species(1, vec![1]), species(2, vec![2])];
        let partial = scores(&[(1, 1, 1.5), (1, 2, 1.0), (2, 2, 1.2)]);
        let st = state(&c, &dag, &sp, &ts, &partial);
        assert_eq!(
            p.next(&st),
            Some(Action::Evaluate {
                species: vec![S(2)],
                terrain: T(1)
            })
        );
        // Matrix complete, nobody mastered anything (threshold 2): breed the
        // two niche holders, each relabelling the terrain it is best on.
        let full = scores(&[(1, 1, 1.5), (1, 2, 1.0), (2, 1, 0.5), (2, 2, 1.2)]);
        let st = state(&c, &dag, &sp, &ts, &full);
        assert_eq!(
            p.next(&st),
            Some(Action::Breed {
                parents: vec![(S(1), vec![T(1)]), (S(2), vec![T(2)])],
                generation: 1,
                routing: Routing::BestParent,
            })
        );
        // Mastery (2.5 ≥ 2) comes first.
        let mastered = scores(&[(1, 1, 2.5), (1, 2, 1.0), (2, 1, 0.5), (2, 2, 1.2)]);
        let st = state(&c, &dag, &sp, &ts, &mastered);
        assert_eq!(p.next(&st), Some(Action::Mutate { terrain: T(1) }));
        // Once bred, the same pair is not bred again and the run is done.
        let mut dag2 = dag.clone();
        dag2.insert(S(3), 1, &[S(1), S(2)]).unwrap();
        let mut sp3 = sp.clone();
        let mut child = species(3, vec![1, 2]);
        child.generation = 1;
        sp3.push(child);
        let s3 = scores(&[
            (1, 1, 1.5),
            (1, 2, 1.0),
            (2, 1, 0.5),
            (2, 2, 1.2),
            (3, 1, 0.6),
            (3, 2, 0.7),
        ]);
        let st = state(&c, &dag2, &sp3, &ts, &s3);
        assert_eq!(p.next(&st), None);
    }

    #[test]
    fn a_dominant_species_leaves_complementary_pairs_to_breed() {
        let mut c = cfg();
        c.limits.max_generations = 2;
        c.limits.max_species = 9;
        let ts = vec![
            terrain(1, TerrainKind::Flat, 0.0, TerrainStatus::Active),
            terrain(2, TerrainKind::Rough, 0.5, TerrainStatus::Active),
        ];
        let mut dag = Pedigree::new();
        for i in 1..=3 {
            dag.insert(S(i), 0, &[]).unwrap();
        }
        dag.insert(S(4), 1, &[S(1), S(2)]).unwrap();
        let mut child = species(4, vec![1, 2]);
        child.generation = 1;
        let sp = vec![
            species(1, vec![1]),
            species(2, vec![2]),
            species(3, vec![2]),
            child,
        ];
        // s3 is best everywhere; s1 beats the child on flat, the child beats
        // s1 on rough.
        let sc = scores(&[
            (1, 1, 1.0),
            (1, 2, 0.5),
            (2, 1, 0.5),
            (2, 2, 0.6),
            (3, 1, 2.0),
            (3, 2, 2.0),
            (4, 1, 0.75),
            (4, 2, 0.75),
        ]);
        let st = state(&c, &dag, &sp, &ts, &sc);
        assert_eq!(
            st.best_pair(),
            Some(Action::Breed {
                parents: vec![(S(1), vec![T(1)]), (S(4), vec![T(2)])],
                generation: 2,
                routing: Routing::BestParent,
            })
        );
    }

    #[test]
    fn when_one_species_dominates_each_specialist_relabels_its_own_terrain() {
        let c = cfg();
        let ts = vec![
            terrain(1, TerrainKind::Flat, 0.0, TerrainStatus::Active),
            terrain(2, TerrainKind::Rough, 0.5, TerrainStatus::Active),
        ];
        let mut dag = Pedigree::new();
        dag.insert(S(1), 0, &[]).unwrap();
        dag.insert(S(2), 0, &[]).unwrap();
        let sp = vec![species(1, vec![1]), species(2, vec![2])];
        let sc = scores(&[(1, 1, 0.5), (1, 2, 0.5), (2, 1, 1.0), (2, 2, 1.25)]);
        let st = state(&c, &dag, &sp, &ts, &sc);
        assert_eq!(
            st.best_pair(),
            Some(Action::Breed {
                parents: vec![(S(1), vec![T(1)]), (S(2), vec![T(2)])],
                generation: 1,
                routing: Routing::Specialist
            })
        );
    }

    #[test]
    fn ties_go_to_the_specialist_of_the_terrain() {
        let sp = vec![species(1, vec![1]), species(2, vec![2])];
        let s = scores(&[(1, 1, 1.0), (1, 2, 1.0), (2, 1, 1.0), (2, 2, 1.0)]);
        assert_eq!(best_on(&sp, &s, T(1)), Some(S(1)));
        assert_eq!(best_on(&sp, &s, T(2)), Some(S(2)));
        assert_eq!(best_on(&sp, &s, T(3)), None);
    }
}
