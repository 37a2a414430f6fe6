//! The pedigree: species as nodes, parent → child edges, held in a petgraph
//! graph whose invariants (acyclic, parents exist, unique ids, no self
//! edges) are checked on every insertion. It is rebuilt from the store at
//! start; the store is the truth, this is the index.

use std::collections::HashMap;

use petgraph::algo::has_path_connecting;
use petgraph::graph::{DiGraph, NodeIndex};
use petgraph::Direction;

use crate::ids::SpeciesId;

/// A broken invariant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DagError {
    /// The id is taken.
    #[error("species {0} is already in the pedigree")]
    Duplicate(SpeciesId),
    /// An edge names a species that is not there.
    #[error("species {0} is not in the pedigree")]
    Unknown(SpeciesId),
    /// parent == child.
    #[error("species {0} cannot be its own parent")]
    SelfEdge(SpeciesId),
    /// The edge would close a cycle.
    #[error("edge {parent} → {child} would make a cycle")]
    Cycle {
        /// The edge's parent.
        parent: SpeciesId,
        /// The edge's child.
        child: SpeciesId,
    },
    /// The same edge twice.
    #[error("edge {parent} → {child} is already there")]
    DuplicateEdge {
        /// The edge's parent.
        parent: SpeciesId,
        /// The edge's child.
        child: SpeciesId,
    },
}

/// A node: species id and generation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Node {
    /// Species id.
    pub id: SpeciesId,
    /// Generation (0 for specialists).
    pub generation: u32,
}

/// The pedigree DAG.
#[derive(Debug, Default, Clone)]
pub struct Pedigree {
    graph: DiGraph<Node, ()>,
    index: HashMap<SpeciesId, NodeIndex>,
}

impl Pedigree {
    /// An empty pedigree.
    pub fn new() -> Self {
        Self::default()
    }

    /// Checks that `id` with `parents` could be inserted, without inserting.
    pub fn check_insert(&self, id: SpeciesId, parents: &[SpeciesId]) -> Result<(), DagError> {
        if self.index.contains_key(&id) {
            return Err(DagError::Duplicate(id));
        }
        for (i, &p) in parents.iter().enumerate() {
            if p == id {
                return Err(DagError::SelfEdge(id));
            }
            if !self.index.contains_key(&p) {
                return Err(DagError::Unknown(p));
            }
            if parents[..i].contains(&p) {
                return Err(DagError::DuplicateEdge {
                    parent: p,
                    child: id,
                });
            }
        }
        Ok(())
    }

    /// Inserts a species with its parents (which must be present).
    pub fn insert(
        &mut self,
        id: SpeciesId,
        generation: u32,
        parents: &[SpeciesId],
    ) -> Result<(), DagError> {
        self.check_insert(id, parents)?;
        let n = self.graph.add_node(Node { id, generation });
        self.index.insert(id, n);
        for p in parents {
            self.graph.add_edge(self.index[p], n, ());
        }
        Ok(())
    }

    /// Adds an edge between two present species, refusing one that would
    /// close a cycle (used when rebuilding from edges stored apart).
    pub fn add_edge(&mut self, parent: SpeciesId, child: SpeciesId) -> Result<(), DagError> {
        if parent == child {
            return Err(DagError::SelfEdge(child));
        }
        let p = *self.index.get(&parent).ok_or(DagError::Unknown(parent))?;
        let c = *self.index.get(&child).ok_or(DagError::Unknown(child))?;
        if self.graph.contains_edge(p, c) {
            return Err(DagError::DuplicateEdge { parent, child });
        }
        if has_path_connecting(&self.graph, c, p, None) {
            return Err(DagError::Cycle { parent, child });
        }
        self.graph.add_edge(p, c, ());
        Ok(())
    }

    /// Species count.
    pub fn len(&self) -> usize {
        self.graph.node_count()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.graph.node_count() == 0
    }

    /// The parents of `id`, ascending.
    pub fn parents(&self, id: SpeciesId) -> Vec<SpeciesId> {
        let Some(&n) = self.index.get(&id) else {
            return Vec::new();
        };
        let mut v: Vec<SpeciesId> = self
            .graph
            .neighbors_directed(n, Direction::Incoming)
            .map(|m| self.graph[m].id)
            .collect();
        v.sort_unstable();
        v
    }

    /// Whether a child of exactly `a` and `b` exists.
    pub fn has_child_of(&self, a: SpeciesId, b: SpeciesId) -> bool {
        let (Some(&na), Some(&nb)) = (self.index.get(&a), self.index.get(&b)) else {
            return false;
        };
        self.graph
            .neighbors_directed(na, Direction::Outgoing)
            .any(|c| {
                let mut ps: Vec<NodeIndex> = self
                    .graph
                    .neighbors_directed(c, Direction::Incoming)
                    .collect();
                ps.sort();
                let mut want = vec![na, nb];
                want.sort();
                ps == want
            })
    }

    /// The highest generation present (0 when empty).
    pub fn max_generation(&self) -> u32 {
        self.graph
            .node_weights()
            .map(|n| n.generation)
            .max()
            .unwrap_or(0)
    }

    /// Whether the graph is acyclic (always, unless a bug slipped through).
    pub fn is_acyclic(&self) -> bool {
        !petgraph::algo::is_cyclic_directed(&self.graph)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use SpeciesId as S;

    fn small() -> Pedigree {
        let mut p = Pedigree::new();
        p.insert(S(1), 0, &[]).unwrap();
        p.insert(S(2), 0, &[]).unwrap();
        p.insert(S(3), 1, &[S(1), S(2)]).unwrap();
        p
    }

    #[test]
    fn no_cycle_can_be_inserted() {
        let mut p = small();
        assert_eq!(
            p.add_edge(S(3), S(1)),
            Err(DagError::Cycle {
                parent: S(3),
                child: S(1)
            })
        );
        p.insert(S(4), 2, &[S(3)]).unwrap();
        assert_eq!(
            p.add_edge(S(4), S(2)),
            Err(DagError::Cycle {
                parent: S(4),
                child: S(2)
            })
        );
        assert!(p.is_acyclic());
        // A legal extra edge is fine.
        p.add_edge(S(1), S(4)).unwrap();
        assert_eq!(p.parents(S(4)), vec![S(1), S(3)]);
    }

    #[test]
    fn parents_must_exist() {
        let mut p = small();
        assert_eq!(
            p.insert(S(5), 1, &[S(1), S(9)]),
            Err(DagError::Unknown(S(9)))
        );
        assert_eq!(p.len(), 3, "nothing half-inserted");
        assert_eq!(p.add_edge(S(9), S(1)), Err(DagError::Unknown(S(9))));
    }

    #[test]
    fn ids_are_unique() {
        let mut p = small();
        assert_eq!(p.insert(S(2), 0, &[]), Err(DagError::Duplicate(S(2))));
    }

    #[test]
    fn no_self_or_duplicate_edges() {
        let mut p = small();
        assert_eq!(p.insert(S(5), 1, &[S(5)]), Err(DagError::SelfEdge(S(5))));
        assert_eq!(p.add_edge(S(3), S(3)), Err(DagError::SelfEdge(S(3))));
        assert_eq!(
            p.insert(S(5), 1, &[S(1), S(1)]),
            Err(DagError::DuplicateEdge {
                parent: S(1),
                child: S(5)
            })
        );
        assert_eq!(
            p.add_edge(S(1), S(3)),
            Err(DagError::DuplicateEdge {
                parent: S(1),
                child: S(3)
            })
        );
    }

    #[test]
    fn queries() {
        let p = small();
        assert!(p.has_child_of(S(2), S(1)));
        assert!(!p.has_child_of(S(1), S(3)));
        assert_eq!(p.max_generation(), 1);
        assert_eq!(p.parents(S(3)), vec![S(1), S(2)]);
    }
}
