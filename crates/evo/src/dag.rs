//! The pedigree: species as nodes, parent → child edges, held in a petgraph
//! graph whose invariants (acyclic, parents exist, unique ids, no self
//! edges) are checked on every insertion. It is rebuilt from the store at
//! start; the store is the truth, this is the index.

use std::collections::HashMap;

use petgraph::algo::has_path_connecting;
use petgraph::graph::{DiGraph, NodeIndex};
use petgraph::Direction;

/// A broken invariant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DagError {
    /// The id is taken.
    #[error("species {0} is already in the pedigree")]
    Duplicate(i64),
    /// An edge names a species that is not there.
    #[error("species {0} is not in the pedigree")]
    Unknown(i64),
    /// parent == child.
    #[error("species {0} cannot be its own parent")]
    SelfEdge(i64),
    /// The edge would close a cycle.
    #[error("edge {parent} → {child} would make a cycle")]
    Cycle {
        /// Parent.
        parent: i64,
        /// Child.
        child: i64,
    },
    /// The same edge twice.
    #[error("edge {parent} → {child} is already there")]
    DuplicateEdge {
        /// Parent.
        parent: i64,
        /// Child.
        child: i64,
    },
}

/// A node: species id and generation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Node {
    /// Species id.
    pub id: i64,
    /// Generation (0 for specialists).
    pub generation: u32,
}

/// The pedigree DAG.
#[derive(Debug, Default, Clone)]
pub struct Pedigree {
    graph: DiGraph<Node, ()>,
    index: HashMap<i64, NodeIndex>,
}

impl Pedigree {
    /// An empty pedigree.
    pub fn new() -> Self {
        Self::default()
    }

    /// Checks that `id` with `parents` could be inserted, without inserting.
    pub fn check_insert(&self, id: i64, parents: &[i64]) -> Result<(), DagError> {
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
    pub fn insert(&mut self, id: i64, generation: u32, parents: &[i64]) -> Result<(), DagError> {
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
    pub fn add_edge(&mut self, parent: i64, child: i64) -> Result<(), DagError> {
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
    pub fn parents(&self, id: i64) -> Vec<i64> {
        let Some(&n) = self.index.get(&id) else {
            return Vec::new();
        };
        let mut v: Vec<i64> = self
            .graph
            .neighbors_directed(n, Direction::Incoming)
            .map(|m| self.graph[m].id)
            .collect();
        v.sort_unstable();
        v
    }

    /// Whether a child of exactly `a` and `b` exists.
    pub fn has_child_of(&self, a: i64, b: i64) -> bool {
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

    fn small() -> Pedigree {
        let mut p = Pedigree::new();
        p.insert(1, 0, &[]).unwrap();
        p.insert(2, 0, &[]).unwrap();
        p.insert(3, 1, &[1, 2]).unwrap();
        p
    }

    #[test]
    fn no_cycle_can_be_inserted() {
        let mut p = small();
        assert_eq!(
            p.add_edge(3, 1),
            Err(DagError::Cycle {
                parent: 3,
                child: 1
            })
        );
        p.insert(4, 2, &[3]).unwrap();
        assert_eq!(
            p.add_edge(4, 2),
            Err(DagError::Cycle {
                parent: 4,
                child: 2
            })
        );
        assert!(p.is_acyclic());
        // A legal extra edge is fine.
        p.add_edge(1, 4).unwrap();
        assert_eq!(p.parents(4), vec![1, 3]);
    }

    #[test]
    fn parents_must_exist() {
        let mut p = small();
        assert_eq!(p.insert(5, 1, &[1, 9]), Err(DagError::Unknown(9)));
        assert_eq!(p.len(), 3, "nothing half-inserted");
        assert_eq!(p.add_edge(9, 1), Err(DagError::Unknown(9)));
    }

    #[test]
    fn ids_are_unique() {
        let mut p = small();
        assert_eq!(p.insert(2, 0, &[]), Err(DagError::Duplicate(2)));
    }

    #[test]
    fn no_self_or_duplicate_edges() {
        let mut p = small();
        assert_eq!(p.insert(5, 1, &[5]), Err(DagError::SelfEdge(5)));
        assert_eq!(p.add_edge(3, 3), Err(DagError::SelfEdge(3)));
        assert_eq!(
            p.insert(5, 1, &[1, 1]),
            Err(DagError::DuplicateEdge {
                parent: 1,
                child: 5
            })
        );
        assert_eq!(
            p.add_edge(1, 3),
            Err(DagError::DuplicateEdge {
                parent: 1,
                child: 3
            })
        );
    }

    #[test]
    fn queries() {
        let p = small();
        assert!(p.has_child_of(2, 1));
        assert!(!p.has_child_of(1, 3));
        assert_eq!(p.max_generation(), 1);
        assert_eq!(p.parents(3), vec![1, 2]);
    }
}
