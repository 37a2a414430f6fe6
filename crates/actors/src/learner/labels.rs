//! The label join: the experts' labels of each batch, kept until the end of
//! the iteration, then matched to the rollout's samples. Plain data: the
//! learner feeds it what arrives on the label stream and what its actors
//! acted on, so its rules are unit-tested without processes.

use std::collections::HashMap;
use std::ops::Range;

use pedigree_learn::RolloutStorage;

/// Labels of one batch by one expert.
pub(super) struct Labels {
    /// Rows of the batch (env index within the actor).
    pub rows: Vec<u32>,
    /// μ_E, `[rows, A]`.
    pub mu: Vec<f32>,
    /// σ_E, `[rows, A]`.
    pub sigma: Vec<f32>,
}

/// One batch of one actor incarnation: `(actor id, pid, batch seq)`.
pub(super) type BatchKey = (u32, u32, u64);

/// What the join needs of one attached actor this iteration.
pub(super) struct ActorSteps<'a> {
    /// Actor id.
    pub id: u32,
    /// Its process (a restarted actor is another incarnation).
    pub pid: u32,
    /// Its envs.
    pub envs: usize,
    /// Its rows in the rollout's env axis.
    pub rows: Range<usize>,
    /// The seq of the batch acted on at each step.
    pub seq_at_step: &'a [u64],
}

/// A label not (yet) received: `(actor index, step, expert)`.
pub(super) type Missing = (usize, usize, usize);

/// The experts' labels received so far.
pub(super) struct LabelBook {
    /// Job terrain index → expert index.
    routing: Vec<Option<usize>>,
    experts: usize,
    labels: HashMap<(BatchKey, u32), Labels>,
}

impl LabelBook {
    /// An empty book for `experts` experts routed by terrain.
    pub fn new(routing: Vec<Option<usize>>, experts: usize) -> LabelBook {
        LabelBook {
            routing,
            experts,
            labels: HashMap::new(),
        }
    }

    /// Experts of the job.
    pub fn experts(&self) -> usize {
        self.experts
    }

    /// Keeps the labels of `batch` by `expert` (a repeat replaces them).
    pub fn insert(&mut self, batch: BatchKey, expert: u32, labels: Labels) {
        self.labels.insert((batch, expert), labels);
    }

    /// Every label the rollout needs and the book lacks: an expert is
    /// needed at a step when a row of the actor is on one of its terrains.
    pub fn missing(&self, actors: &[ActorSteps], storage: &RolloutStorage) -> Vec<Missing> {
        let n = storage.envs;
        let mut out = Vec::new();
        for (k, a) in actors.iter().enumerate() {
            for (t, &seq) in a.seq_at_step.iter().enumerate() {
                let mut want = vec![false; self.experts];
                for row in a.rows.clone() {
                    let terrain = storage.groups[t * n + row] as usize;
                    if let Some(Some(e)) = self.routing.get(terrain) {
                        want[*e] = true;
                    }
                }
                for (e, w) in want.into_iter().enumerate() {
                    if w && !self.labels.contains_key(&((a.id, a.pid, seq), e as u32)) {
                        out.push((k, t, e));
                    }
                }
            }
        }
        out
    }

    /// Experts that are missing labels and have sent none at all: a dead
    /// expert, not a late batch.
    pub fn silent(&self, missing: &[Missing]) -> Vec<usize> {
        let mut lacking = vec![false; self.experts];
        for &(_, _, e) in missing {
            lacking[e] = true;
        }
        (0..self.experts)
            .filter(|&e| lacking[e] && !self.labels.keys().any(|k| k.1 == e as u32))
            .collect()
    }

    /// Writes every label the book holds into the rollout.
    pub fn copy_into(&self, actors: &[ActorSteps], storage: &mut RolloutStorage) {
        let (n, a_dim) = (storage.envs, storage.action_dim);
        for a in actors {
            for (t, &seq) in a.seq_at_step.iter().enumerate() {
                for e in 0..self.experts as u32 {
                    let Some(l) = self.labels.get(&((a.id, a.pid, seq), e)) else {
                        continue;
                    };
                    for (j, &row) in l.rows.iter().enumerate() {
                        if row as usize >= a.envs {
                            continue;
                        }
                        let sample = t * n + a.rows.start + row as usize;
                        let span = j * a_dim..(j + 1) * a_dim;
                        storage.set_label(sample, &l.mu[span.clone()], &l.sigma[span]);
                    }
                }
            }
        }
    }

    /// Drops what the next iteration cannot use: labels of batches older
    /// than each actor incarnation's `current` one, and of incarnations
    /// that left.
    pub fn retain_from(&mut self, current: &HashMap<(u32, u32), u64>) {
        self.labels
            .retain(|k, _| current.get(&(k.0 .0, k.0 .1)).is_some_and(|&s| k.0 .2 >= s));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two steps of two actors with two envs each; terrain 0 goes to
    /// expert 0, terrain 1 to nobody.
    fn storage() -> RolloutStorage {
        let mut s = RolloutStorage::new(2, 4, 3, 2);
        // Actor 0 (rows 0..2) on terrain 0; actor 1 (rows 2..4) on terrain 1.
        s.groups = vec![0, 0, 1, 1, 0, 0, 1, 1];
        s
    }

    fn labels(rows: &[u32], value: f32) -> Labels {
        Labels {
            rows: rows.to_vec(),
            mu: vec![value; rows.len() * 2],
            sigma: vec![value / 10.0; rows.len() * 2],
        }
    }

    #[test]
    fn only_routed_rows_are_needed_and_copied_and_old_batches_dropped() {
        let mut storage = storage();
        let mut book = LabelBook::new(vec![Some(0), None], 1);
        let seqs = [[5u64, 6], [9, 10]];
        let actors = [
            ActorSteps {
                id: 1,
                pid: 100,
                envs: 2,
                rows: 0..2,
                seq_at_step: &seqs[0],
            },
            ActorSteps {
                id: 2,
                pid: 200,
                envs: 2,
                rows: 2..4,
                seq_at_step: &seqs[1],
            },
        ];
        // Only actor 0's terrain is routed: it needs both steps' labels.
        assert_eq!(book.missing(&actors, &storage), vec![(0, 0, 0), (0, 1, 0)]);
        assert_eq!(
            book.silent(&book.missing(&actors, &storage)),
            vec![0],
            "no label yet"
        );
        book.insert((1, 100, 5), 0, labels(&[0, 1], 1.0));
        // Another incarnation's batch of the same seq does not count.
        book.insert((1, 101, 6), 0, labels(&[0, 1], 9.0));
        let missing = book.missing(&actors, &storage);
        assert_eq!(missing, vec![(0, 1, 0)]);
        assert!(
            book.silent(&missing).is_empty(),
            "expert 0 is late, not dead"
        );
        book.copy_into(&actors, &mut storage);
        assert_eq!(
            storage.label_mask,
            vec![1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        );
        assert_eq!(&storage.expert_mu[..4], &[1.0; 4]);
        assert_eq!(&storage.expert_sigma[..4], &[0.1; 4]);
        assert!(storage.expert_mu[4..].iter().all(|&x| x == 0.0));
        // Next iteration starts at actor 1's batch 6: batch 5 goes, as does
        // the incarnation that is not attached.
        book.retain_from(&HashMap::from([((1, 100), 6), ((2, 200), 11)]));
        book.insert((1, 100, 6), 0, labels(&[0], 2.0));
        assert_eq!(book.labels.len(), 1);
    }

    #[test]
    fn rows_beyond_the_actor_s_envs_are_ignored() {
        let mut storage = storage();
        let mut book = LabelBook::new(vec![Some(0), Some(0)], 1);
        let seqs = [7u64, 8];
        let actors = [ActorSteps {
            id: 1,
            pid: 1,
            envs: 2,
            rows: 0..2,
            seq_at_step: &seqs,
        }];
        book.insert((1, 1, 7), 0, labels(&[0, 5], 3.0));
        book.copy_into(&actors, &mut storage);
        assert_eq!(storage.label_mask[..2], [1.0, 0.0]);
    }
}
