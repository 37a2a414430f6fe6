//! The learner's side of the iceoryx2 messages: obs batches in (hellos,
//! goodbyes, step answers, handed to the roster), actions and restarts out
//! (one stream per actor), refusals, and the experts' labels in.

use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::sample::Sample;
use pedigree_learn::LearnError;
use pedigree_proto::ipc::{
    read_batch, read_labels, ActionHeader, ActionKind, ActorCurricula, BatchHeader, BatchMessage,
    IPC_LAYOUT_VERSION,
};

use super::env::{env_err, IpcEnv};
use super::labels::Labels;
use super::roster::{Batch, Hello, Member};
use crate::ipc::{self, ActionService, Ipc};

/// A batch of observations as it came, read in place.
pub(super) type ObsSample = Sample<Ipc, [u8], BatchHeader>;

/// A member's ports: its action stream and the batch it acts on next.
pub(super) struct Ports {
    publisher: Publisher<Ipc, [f32], ActionHeader>,
    notifier: Notifier<Ipc>,
    _service: ActionService,
    /// The batch whose observations the student acts on next.
    pub(super) latest: Option<ObsSample>,
}

type Actor = Member<Ports>;

impl IpcEnv {
    /// Takes every obs message waiting: joins, leaves and step answers.
    pub(super) fn poll(&mut self) -> Result<(), LearnError> {
        loop {
            let Some(s) = self
                .obs_sub
                .receive()
                .map_err(|e| env_err(format!("obs receive: {e:?}")))?
            else {
                break;
            };
            let h = *s.user_header();
            let who = (h.actor_id, h.pid);
            // A batch this learner cannot read is the sender's fault: it is
            // dropped with a line in the log, and the learner goes on.
            let msg = match read_batch(&h, s.payload(), self.spec.obs_dim) {
                Ok(msg) => msg,
                Err(why) => {
                    let sender = h.sender();
                    self.log_drop(&sender, "a batch", &why.to_string());
                    continue;
                }
            };
            let continued = matches!(
                msg,
                BatchMessage::Fresh {
                    continued: true,
                    ..
                }
            );
            match msg {
                BatchMessage::Hello { envs } => {
                    if let Hello::Refused(why) = self.roster.hello(who, envs, h.layout_hash) {
                        self.log(&format!("refused {}: {why}", h.sender()));
                        self.refuse(h.actor_id, h.pid);
                    }
                }
                BatchMessage::Bye => {
                    let left = self.roster.bye(who).is_some();
                    if left {
                        self.log(&format!("{} left", h.sender()));
                    }
                }
                BatchMessage::Saved { written } => {
                    if let Some(a) = self
                        .roster
                        .members
                        .iter_mut()
                        .find(|a| (a.id, a.pid) == who && !a.gone)
                    {
                        a.saved = Some(written);
                    }
                }
                BatchMessage::Step(sec) | BatchMessage::Fresh { sections: sec, .. } => {
                    match self
                        .roster
                        .batch(who, sec.terrain.len(), h.layout_hash, h.seq)
                    {
                        Batch::Stranger | Batch::Stale(_) => {}
                        Batch::Misfit(_, why) => self.log(&format!(
                            "sim {} sent a batch that does not fit ({why}); dropped",
                            h.actor_id
                        )),
                        Batch::Answer(i) => {
                            let a = &mut self.roster.members[i];
                            a.groups.copy_from_slice(sec.terrain);
                            a.curricula.copy_from(&sec);
                            a.received_ns = ipc::monotonic_ns();
                            a.serve_from_ns = a.received_ns;
                            a.seq = Some(h.seq);
                            a.ports.latest = Some(s);
                            a.awaiting_since = None;
                            a.ready = true;
                            a.continued = continued;
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Tells an actor whose hello was refused so, on a stream of its own.
    pub(super) fn refuse(&mut self, id: u32, pid: u32) {
        if let Ok(service) = ActionService::open(&self.node, &self.job, id, pid) {
            if let Ok(p) = service.pubsub.publisher_builder().create() {
                if let Ok(mut s) = p.loan_slice(0) {
                    *s.user_header_mut() = ActionHeader {
                        layout_version: IPC_LAYOUT_VERSION,
                        kind: ActionKind::Refuse as u32,
                        layout_hash: self.layout_hash,
                        ..Default::default()
                    };
                    let _ = s.send();
                }
                if let Ok(n) = ipc::notifier(&service.event, "action") {
                    let _ = n.notify();
                }
            }
        }
    }

    pub(super) fn send(
        &self,
        a: &Actor,
        kind: ActionKind,
        actions: &[f32],
    ) -> Result<(), LearnError> {
        self.send_at(a, kind, actions, self.epoch)
    }

    /// [`IpcEnv::send`] with the header's `epoch` given (a checkpoint's
    /// iteration for `Save` and `Load`).
    fn send_at(
        &self,
        a: &Actor,
        kind: ActionKind,
        actions: &[f32],
        epoch: u64,
    ) -> Result<(), LearnError> {
        let mut s = a
            .ports
            .publisher
            .loan_slice(actions.len())
            .map_err(|e| env_err(format!("actions for sim {}: {e:?}", a.id)))?;
        s.payload_mut().copy_from_slice(actions);
        *s.user_header_mut() = ActionHeader {
            layout_version: IPC_LAYOUT_VERSION,
            kind: kind as u32,
            layout_hash: self.layout_hash,
            seq: a.seq(),
            policy_version: self.policy_version,
            epoch,
            service_ns: ipc::monotonic_ns().saturating_sub(a.received_ns),
        };
        s.send()
            .map_err(|e| env_err(format!("actions for sim {}: {e:?}", a.id)))?;
        a.ports
            .notifier
            .notify()
            .map_err(|e| env_err(format!("wake-up of sim {}: {e:?}", a.id)))?;
        Ok(())
    }

    /// Sends `Restart` to actor `i` (with its predecessor's curricula, if
    /// any) and waits for its fresh batch.
    pub(super) fn restart_actor(&mut self, i: usize) -> Result<bool, LearnError> {
        Ok(self.start_actor(i, None)?.is_some())
    }

    /// Sends `Load` of the checkpoint of `iteration` to actor `i` (with its
    /// predecessor's curricula, for a restart where the state does not
    /// load) and waits for its fresh batch: whether its episodes go on
    /// from the saved state, or `None` where it sent none.
    pub(super) fn load_actor(
        &mut self,
        i: usize,
        iteration: u64,
    ) -> Result<Option<bool>, LearnError> {
        self.start_actor(i, Some(iteration))
    }

    fn start_actor(&mut self, i: usize, load: Option<u64>) -> Result<Option<bool>, LearnError> {
        let (id, pid, envs) = {
            let a = &self.roster.members[i];
            (a.id, a.pid, a.envs)
        };
        let curricula = self.roster.take_curricula(id, envs);
        let payload = curricula
            .as_ref()
            .map(ActorCurricula::to_wire)
            .unwrap_or_default();
        match load {
            None => self.send(&self.roster.members[i], ActionKind::Restart, &payload)?,
            Some(it) => self.send_at(&self.roster.members[i], ActionKind::Load, &payload, it)?,
        }
        if curricula.is_some() && load.is_none() {
            self.log(&format!(
                "sim {id} (pid {pid}) continues the curricula of its predecessor"
            ));
        }
        self.roster.members[i].awaiting_since = Some(Instant::now());
        let deadline = Instant::now() + self.actor_timeout;
        loop {
            self.poll()?;
            let a = &mut self.roster.members[i];
            if a.ready {
                a.ready = false;
                return Ok(Some(a.continued));
            }
            if a.gone || !ipc::pid_alive(a.pid) || Instant::now() >= deadline {
                a.gone = true;
                a.awaiting_since = None;
                return Ok(None);
            }
            let _ = self
                .obs_listener
                .timed_wait(|_| {}, Duration::from_millis(50));
        }
    }

    /// Asks every live actor to save its state for the checkpoint of
    /// `iteration` and waits (up to `graph.actor_timeout_s`) for the
    /// answers: each member's `saved` says how it went (`None`: no answer).
    pub(super) fn save_actors(&mut self, iteration: u64) -> Result<(), LearnError> {
        for a in &mut self.roster.members {
            a.saved = None;
        }
        for a in self.roster.members.iter().filter(|a| !a.gone) {
            self.send_at(a, ActionKind::Save, &[], iteration)?;
        }
        let deadline = Instant::now() + self.actor_timeout;
        loop {
            self.poll()?;
            let waiting = self
                .roster
                .members
                .iter()
                .any(|a| !a.gone && a.saved.is_none() && ipc::pid_alive(a.pid));
            if !waiting || Instant::now() >= deadline {
                return Ok(());
            }
            let _ = self
                .obs_listener
                .timed_wait(|_| {}, Duration::from_millis(50));
        }
    }

    /// Admits the actors that said hello: opens their action streams,
    /// starts their episodes and waits for their first observations.
    pub(super) fn admit(&mut self) -> Result<bool, LearnError> {
        let mut joined = false;
        for ((id, pid), envs) in self.roster.take_hellos() {
            if !ipc::pid_alive(pid) {
                continue;
            }
            let service = ActionService::open(&self.node, &self.job, id, pid).map_err(env_err)?;
            let publisher = service
                .pubsub
                .publisher_builder()
                // Room for actions and for a restart's curricula (2 per env).
                .initial_max_slice_len(envs * self.spec.action_dim.max(2))
                .create()
                .map_err(|e| env_err(format!("action publisher for sim {id}: {e:?}")))?;
            let notifier =
                ipc::notifier(&service.event, &format!("action (sim {id})")).map_err(env_err)?;
            let ports = Ports {
                publisher,
                notifier,
                _service: service,
                latest: None,
            };
            self.roster.members.push(Member::new(id, pid, envs, ports));
            let i = self.roster.members.len() - 1;
            if self.restart_actor(i)? {
                joined = true;
                let (actors, total) = (self.roster.members.len(), self.roster.total_envs());
                self.log(&format!(
                    "sim {id} (pid {pid}) joined with {envs} envs: {actors} actors, {total} envs"
                ));
            } else {
                self.roster.members.pop();
                self.log(&format!(
                    "sim {id} (pid {pid}) said hello but never sent observations; dropped"
                ));
            }
        }
        Ok(joined)
    }

    pub(super) fn drain_labels(&mut self) -> Result<(), LearnError> {
        let _ = self.label_listener.try_wait(|_| {});
        while let Some(s) = self
            .label_sub
            .receive()
            .map_err(|e| env_err(format!("labels receive: {e:?}")))?
        {
            let h = *s.user_header();
            let (rows, mu, sigma) = match read_labels(&h, s.payload(), self.spec.action_dim) {
                Ok(sections) => sections,
                Err(why) => {
                    self.log_drop(&format!("expert {}", h.expert), "labels", &why.to_string());
                    continue;
                }
            };
            self.labels.insert(
                (h.actor_id, h.pid, h.seq),
                h.expert,
                Labels {
                    rows: rows.to_vec(),
                    mu: mu.to_vec(),
                    sigma: sigma.to_vec(),
                },
            );
        }
        Ok(())
    }
}
