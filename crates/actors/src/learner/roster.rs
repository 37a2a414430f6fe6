//! The roster: the sim actors attached to the job, admitted at iteration
//! boundaries (a restarted actor carrying on its predecessor's curricula),
//! refused when they do not fit, and dropped when gone. Plain data, generic
//! over each member's ports: the learner feeds it the headers that arrive
//! and asks it what to do, so its rules are unit-tested without processes.

use std::collections::HashMap;
use std::ops::Range;
use std::time::{Duration, Instant};

use pedigree_proto::ipc::{ActorCurricula, MAX_ENVS_PER_ACTOR};

/// An actor incarnation: `(actor id, pid)`. A restarted actor keeps its id
/// under a new pid.
pub(super) type Incarnation = (u32, u32);

/// One attached sim actor (one segment of the env rows) and its ports `P`.
pub(super) struct Member<P> {
    pub id: u32,
    pub pid: u32,
    pub envs: usize,
    pub ports: P,
    /// Seq of the batch the student acts on next; `None` before the first.
    pub seq: Option<u64>,
    /// When that batch came (monotonic ns), for the sim's service time.
    pub received_ns: u64,
    /// Start of the learner's service-time figure for this batch.
    pub serve_from_ns: u64,
    /// Terrain of each env, from the latest batch.
    pub groups: Vec<u32>,
    /// Curriculum distance and terrain level of each env, from the latest
    /// batch.
    pub curricula: ActorCurricula,
    /// Seq of the obs acted on at each step of this iteration.
    pub seq_at_step: Vec<u64>,
    /// When actions went out and no answer came yet.
    pub awaiting_since: Option<Instant>,
    /// A step answer received but not yet handed to the runner.
    pub ready: bool,
    pub gone: bool,
    /// The answer to the last save request: `Some(true)` once the state
    /// file is written, `Some(false)` where it could not be.
    pub saved: Option<bool>,
    /// Its last fresh batch went on from a saved state.
    pub continued: bool,
}

impl<P> Member<P> {
    /// A member that has not sent a batch yet.
    pub fn new(id: u32, pid: u32, envs: usize, ports: P) -> Member<P> {
        Member {
            id,
            pid,
            envs,
            ports,
            seq: None,
            received_ns: 0,
            serve_from_ns: 0,
            groups: vec![0; envs],
            curricula: ActorCurricula::zeros(envs),
            seq_at_step: Vec::new(),
            awaiting_since: None,
            ready: false,
            saved: None,
            continued: false,
            gone: false,
        }
    }

    /// Seq of the latest batch (0 before the first, so the first answer
    /// awaited is seq 1).
    pub fn seq(&self) -> u64 {
        self.seq.unwrap_or(0)
    }
}

/// Members removed at an iteration boundary, each with whether its process
/// had died.
pub(super) type Dropped<P> = Vec<(Member<P>, bool)>;

/// What to do with a hello.
#[derive(Debug, PartialEq)]
pub(super) enum Hello {
    /// Queued: admitted at the next iteration boundary.
    Queued,
    /// Already a member or already queued.
    Ignored,
    /// Its observation layout is not the job's: tell it so.
    Refused(String),
}

/// What to do with a step batch.
#[derive(Debug, PartialEq)]
pub(super) enum Batch {
    /// Not from a member (a stray or refused actor).
    Stranger,
    /// From member `i`, but not the answer it is waiting for.
    Stale(usize),
    /// Member `i`'s batch does not fit its admission; it is marked gone.
    Misfit(usize, String),
    /// The answer member `i` was waiting for: take its rows.
    Answer(usize),
}

/// The attached actors, the hellos waiting for admission and the curricula
/// of actors that left.
pub(super) struct Roster<P> {
    layout_hash: u64,
    pub members: Vec<Member<P>>,
    hellos: HashMap<Incarnation, usize>,
    /// Curricula by sim actor id: of actors that left (a restarted
    /// incarnation continues from them) and from a checkpoint.
    curricula: HashMap<u32, ActorCurricula>,
}

impl<P> Roster<P> {
    /// An empty roster for a job whose observation layout hashes to
    /// `layout_hash`.
    pub fn new(layout_hash: u64) -> Roster<P> {
        Roster {
            layout_hash,
            members: Vec::new(),
            hellos: HashMap::new(),
            curricula: HashMap::new(),
        }
    }

    fn member(&self, who: Incarnation) -> Option<usize> {
        self.members.iter().position(|m| (m.id, m.pid) == who)
    }

    /// An actor said hello with `envs` envs of layout `layout_hash`.
    pub fn hello(&mut self, who: Incarnation, envs: usize, layout_hash: u64) -> Hello {
        if self.member(who).is_some() || self.hellos.contains_key(&who) {
            return Hello::Ignored;
        }
        if layout_hash != self.layout_hash {
            return Hello::Refused(format!(
                "layout hash {layout_hash:016x} is not the job's {:016x}",
                self.layout_hash
            ));
        }
        if envs == 0 || envs > MAX_ENVS_PER_ACTOR {
            return Hello::Refused(format!(
                "{envs} envs: an actor brings 1 to {MAX_ENVS_PER_ACTOR}"
            ));
        }
        self.hellos.insert(who, envs);
        Hello::Queued
    }

    /// An actor said goodbye: forgets its hello, and marks it gone if it
    /// is a member (returning its index).
    pub fn bye(&mut self, who: Incarnation) -> Option<usize> {
        self.hellos.remove(&who);
        let i = self.member(who)?;
        self.members[i].gone = true;
        Some(i)
    }

    /// A step (or fresh) batch with seq `seq` of `envs` envs of layout
    /// `layout_hash` came from `who`.
    pub fn batch(&mut self, who: Incarnation, envs: usize, layout_hash: u64, seq: u64) -> Batch {
        let Some(i) = self.member(who) else {
            return Batch::Stranger;
        };
        let m = &mut self.members[i];
        if layout_hash != self.layout_hash || envs != m.envs {
            m.gone = true;
            return Batch::Misfit(
                i,
                format!(
                    "layout {layout_hash:016x}, {envs} envs, where it joined with {:016x}, {} envs",
                    self.layout_hash, m.envs
                ),
            );
        }
        if m.awaiting_since.is_none() || seq != m.seq() + 1 {
            return Batch::Stale(i);
        }
        Batch::Answer(i)
    }

    /// Takes the hellos waiting for admission.
    pub fn take_hellos(&mut self) -> Vec<(Incarnation, usize)> {
        let mut hellos: Vec<_> = self.hellos.drain().collect();
        hellos.sort_unstable();
        hellos
    }

    /// The curricula actor `id` continues when it (re)starts with `envs`
    /// envs: those of its predecessor, taken, or none (a fresh start) when
    /// there are none or they are for another number of envs.
    pub fn take_curricula(&mut self, id: u32, envs: usize) -> Option<ActorCurricula> {
        match self.curricula.get(&id) {
            Some(c) if c.len() == envs => self.curricula.remove(&id),
            _ => None,
        }
    }

    /// Row ranges of the members, in order.
    pub fn segments(&self) -> Vec<Range<usize>> {
        let mut row = 0;
        self.members
            .iter()
            .map(|m| {
                row += m.envs;
                row - m.envs..row
            })
            .collect()
    }

    /// Envs of all members.
    pub fn total_envs(&self) -> usize {
        self.members.iter().map(|m| m.envs).sum()
    }

    /// Removes the members that are gone or whose process is not `alive`,
    /// keeping the curricula of those that sent a batch for a successor.
    /// Returns, for each row of the kept members, its row before, and the
    /// removed members with whether their process had died.
    pub fn drop_gone(&mut self, alive: impl Fn(u32) -> bool) -> (Vec<Option<usize>>, Dropped<P>) {
        let old = self.segments();
        let mut origin = Vec::new();
        let mut dropped = Vec::new();
        for (m, rows) in std::mem::take(&mut self.members).into_iter().zip(old) {
            let dead = !alive(m.pid);
            if m.gone || dead {
                if m.seq.is_some() {
                    self.curricula.insert(m.id, m.curricula.clone());
                }
                dropped.push((m, dead));
            } else {
                origin.extend(rows.map(Some));
                self.members.push(m);
            }
        }
        (origin, dropped)
    }

    /// Members waiting for an answer longer than `timeout`, or whose
    /// process is not `alive`: each is marked gone and returned with
    /// whether it died.
    pub fn overdue(
        &mut self,
        timeout: Duration,
        alive: impl Fn(u32) -> bool,
    ) -> Vec<(usize, bool)> {
        let mut out = Vec::new();
        for (i, m) in self.members.iter_mut().enumerate() {
            let Some(since) = m.awaiting_since else {
                continue;
            };
            let dead = !alive(m.pid);
            if dead || since.elapsed() >= timeout {
                m.gone = true;
                out.push((i, dead));
            }
        }
        out
    }

    /// The curricula by actor id, for a checkpoint: those of actors that
    /// left, overwritten by the current members' (the batches bring their
    /// distances and levels).
    pub fn curricula(&self) -> HashMap<u32, ActorCurricula> {
        let mut curricula = self.curricula.clone();
        for m in &self.members {
            if m.seq.is_some() {
                curricula.insert(m.id, m.curricula.clone());
            }
        }
        curricula
    }

    /// Restores [`Roster::curricula`] from a checkpoint.
    pub fn load_curricula(&mut self, curricula: HashMap<u32, ActorCurricula>) {
        self.curricula = curricula;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HASH: u64 = 0xabc;

    /// A roster of members `(id, pid, envs)` that have each sent a batch
    /// with distances `id + 0.5` on level `id`.
    fn roster(members: &[(u32, u32, usize)]) -> Roster<()> {
        let mut r = Roster::new(HASH);
        for &(id, pid, envs) in members {
            let mut m = Member::new(id, pid, envs, ());
            m.seq = Some(1);
            m.curricula = carried(id, envs);
            r.members.push(m);
        }
        r
    }

    /// The curricula of [`roster`]'s member `id`.
    fn carried(id: u32, envs: usize) -> ActorCurricula {
        ActorCurricula {
            distance: vec![id as f32 + 0.5; envs],
            level: vec![id; envs],
        }
    }

    #[test]
    fn a_hello_is_queued_once_and_a_foreign_layout_refused() {
        let mut r = roster(&[(0, 100, 2)]);
        assert_eq!(r.hello((1, 101), 4, HASH), Hello::Queued);
        assert_eq!(r.hello((1, 101), 4, HASH), Hello::Ignored);
        assert_eq!(r.hello((0, 100), 2, HASH), Hello::Ignored, "a member");
        // A header claiming no envs or billions is refused, not sized for.
        for envs in [0, MAX_ENVS_PER_ACTOR + 1, u32::MAX as usize] {
            assert!(matches!(r.hello((9, 109), envs, HASH), Hello::Refused(_)));
        }
        match r.hello((2, 102), 4, 0xdef) {
            Hello::Refused(why) => assert!(why.contains("0000000000000def"), "{why}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(r.take_hellos(), vec![((1, 101), 4)]);
        assert!(r.take_hellos().is_empty());
        // A goodbye before admission withdraws the hello.
        r.hello((3, 103), 1, HASH);
        assert_eq!(r.bye((3, 103)), None);
        assert!(r.take_hellos().is_empty());
    }

    #[test]
    fn only_the_awaited_answer_is_taken_and_a_misfit_is_dropped() {
        let mut r = roster(&[(0, 100, 2), (1, 101, 3)]);
        assert_eq!(r.batch((9, 109), 2, HASH, 2), Batch::Stranger);
        assert_eq!(
            r.batch((0, 100), 2, HASH, 2),
            Batch::Stale(0),
            "not awaited"
        );
        r.members[0].awaiting_since = Some(Instant::now());
        assert_eq!(
            r.batch((0, 100), 2, HASH, 3),
            Batch::Stale(0),
            "a skipped seq"
        );
        assert_eq!(r.batch((0, 100), 2, HASH, 2), Batch::Answer(0));
        // The same actor id under another pid is another incarnation.
        assert_eq!(r.batch((0, 999), 2, HASH, 2), Batch::Stranger);
        assert!(matches!(r.batch((1, 101), 4, HASH, 2), Batch::Misfit(1, _)));
        assert!(r.members[1].gone);
        assert!(matches!(
            r.batch((0, 100), 2, 0xdef, 2),
            Batch::Misfit(0, _)
        ));
    }

    #[test]
    fn dropping_at_the_boundary_maps_the_kept_rows_and_keeps_curricula() {
        let mut r = roster(&[(0, 100, 2), (1, 101, 3), (2, 102, 1)]);
        assert_eq!(r.segments(), vec![0..2, 2..5, 5..6]);
        r.bye((1, 101));
        // Actor 2's process died without a word; actor 3 never sent a batch.
        r.members.push(Member::new(3, 103, 2, ()));
        r.members[3].gone = true;
        let (origin, dropped) = r.drop_gone(|pid| pid != 102);
        assert_eq!(origin, vec![Some(0), Some(1)]);
        let gone: Vec<(u32, bool)> = dropped.iter().map(|(m, dead)| (m.id, *dead)).collect();
        assert_eq!(gone, vec![(1, false), (2, true), (3, false)]);
        assert_eq!(r.segments(), vec![0..2]);
        let c = r.curricula();
        assert_eq!(c[&1], carried(1, 3));
        assert_eq!(c[&2], carried(2, 1));
        assert!(!c.contains_key(&3), "no batch, no curriculum");
    }

    #[test]
    fn a_restarted_actor_continues_its_predecessors_curricula_if_it_fits() {
        let mut r = roster(&[(0, 100, 2), (1, 101, 3)]);
        r.bye((0, 100));
        r.bye((1, 101));
        r.drop_gone(|_| true);
        assert_eq!(r.take_curricula(0, 2), Some(carried(0, 2)));
        assert_eq!(r.take_curricula(0, 2), None, "taken once");
        assert_eq!(
            r.take_curricula(1, 4),
            None,
            "another env count starts afresh"
        );
        assert_eq!(
            r.take_curricula(1, 3),
            Some(carried(1, 3)),
            "and leaves them"
        );
        assert_eq!(r.take_curricula(7, 3), None);
    }

    #[test]
    fn curricula_survive_a_checkpoint_round_trip() {
        let mut r = roster(&[(0, 100, 2)]);
        let mut fresh: Roster<()> = Roster::new(HASH);
        fresh.load_curricula(r.curricula());
        assert_eq!(fresh.take_curricula(0, 2), Some(carried(0, 2)));
        // A member's current curricula win over an older departed record.
        r.load_curricula(HashMap::from([(0, carried(8, 2))]));
        assert_eq!(r.curricula()[&0], carried(0, 2));
    }

    #[test]
    fn a_silent_or_dead_member_is_overdue() {
        let mut r = roster(&[(0, 100, 1), (1, 101, 1), (2, 102, 1)]);
        let long_ago = Instant::now() - Duration::from_secs(10);
        r.members[0].awaiting_since = Some(long_ago);
        r.members[1].awaiting_since = Some(Instant::now());
        r.members[2].awaiting_since = Some(Instant::now());
        let overdue = r.overdue(Duration::from_secs(5), |pid| pid != 102);
        assert_eq!(overdue, vec![(0, false), (2, true)]);
        assert!(r.members[0].gone && !r.members[1].gone && r.members[2].gone);
    }
}
