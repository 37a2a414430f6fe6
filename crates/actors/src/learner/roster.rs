//! The roster: the sim actors attached to the job, admitted at iteration
//! boundaries (with the curriculum a restarted actor carries on), refused
//! when they do not fit, restarted at a new epoch and dropped when gone.

use super::*;

/// One attached sim actor (one segment of the env rows).
pub(super) struct Actor {
    pub(super) id: u32,
    pub(super) pid: u32,
    pub(super) envs: usize,
    pub(super) publisher: Publisher<Ipc, [f32], ActionHeader>,
    pub(super) notifier: Notifier<Ipc>,
    pub(super) _service: ActionService,
    /// The batch whose observations the student acts on next.
    pub(super) latest: Option<ObsSample>,
    pub(super) received_ns: u64,
    /// Start of the learner's service-time figure for this batch.
    pub(super) serve_from_ns: u64,
    pub(super) groups: Vec<u32>,
    pub(super) distance: Vec<f32>,
    /// Seq of the obs acted on at each step of this iteration.
    pub(super) seq_at_step: Vec<u64>,
    /// When actions went out and no answer came yet.
    pub(super) awaiting_since: Option<Instant>,
    /// A step answer received but not yet handed to the runner.
    pub(super) ready: bool,
    pub(super) gone: bool,
}

impl Actor {
    pub(super) fn seq(&self) -> u64 {
        self.latest.as_ref().map_or(0, |s| s.user_header().seq)
    }
}

impl IpcEnv {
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
            if h.layout_version != IPC_LAYOUT_VERSION {
                self.log(&format!(
                    "dropping a batch of sim {} (pid {}): IPC layout version {} is not {IPC_LAYOUT_VERSION}",
                    h.actor_id, h.pid, h.layout_version
                ));
                continue;
            }
            let member = self
                .actors
                .iter()
                .position(|a| a.id == h.actor_id && a.pid == h.pid);
            match BatchKind::from_u32(h.kind) {
                Some(BatchKind::Hello)
                    if member.is_none() && !self.hellos.contains_key(&(h.actor_id, h.pid)) =>
                {
                    if h.layout_hash != self.layout_hash {
                        self.log(&format!(
                            "refused sim {} (pid {}): layout hash {:016x} is not the job's {:016x}",
                            h.actor_id, h.pid, h.layout_hash, self.layout_hash
                        ));
                        self.refuse(h.actor_id, h.pid);
                        continue;
                    }
                    self.hellos.insert((h.actor_id, h.pid), h.envs);
                }
                Some(BatchKind::Hello) => {}
                Some(BatchKind::Bye) => {
                    self.hellos.remove(&(h.actor_id, h.pid));
                    if let Some(i) = member {
                        self.actors[i].gone = true;
                        let msg = format!("sim {} (pid {}) left", h.actor_id, h.pid);
                        self.log(&msg);
                    }
                }
                Some(BatchKind::Step | BatchKind::Fresh) => {
                    let Some(i) = member else { continue };
                    if h.layout_hash != self.layout_hash || h.envs as usize != self.actors[i].envs {
                        self.actors[i].gone = true;
                        let msg = format!("sim {} sent a batch that does not fit (layout {:016x}, {} envs); dropped", h.actor_id, h.layout_hash, h.envs);
                        self.log(&msg);
                        continue;
                    }
                    let a = &mut self.actors[i];
                    if a.awaiting_since.is_none() || h.seq != a.seq() + 1 {
                        continue;
                    }
                    let layout = BatchLayout {
                        envs: a.envs,
                        obs_dim: self.spec.obs_dim,
                    };
                    let sec = layout.split(s.payload()).map_err(env_err)?;
                    a.groups.copy_from_slice(sec.terrain);
                    a.distance.copy_from_slice(sec.distance);
                    a.received_ns = ipc::monotonic_ns();
                    a.serve_from_ns = a.received_ns;
                    a.latest = Some(s);
                    a.awaiting_since = None;
                    a.ready = true;
                }
                None => {}
            }
        }
        Ok(())
    }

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
        let mut s = a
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
            epoch: self.epoch,
            service_ns: ipc::monotonic_ns().saturating_sub(a.received_ns),
        };
        s.send()
            .map_err(|e| env_err(format!("actions for sim {}: {e:?}", a.id)))?;
        a.notifier
            .notify()
            .map_err(|e| env_err(format!("wake-up of sim {}: {e:?}", a.id)))?;
        Ok(())
    }

    /// Sends `Restart` to actor `i` and waits for its fresh batch.
    pub(super) fn restart_actor(&mut self, i: usize) -> Result<bool, LearnError> {
        let a = &self.actors[i];
        let curriculum = match self.curricula.get(&a.id) {
            Some(d) if d.len() == a.envs => self.curricula.remove(&a.id).unwrap_or_default(),
            _ => Vec::new(),
        };
        let restored = !curriculum.is_empty();
        let a = &self.actors[i];
        self.send(a, ActionKind::Restart, &curriculum)?;
        if restored {
            let (id, pid) = (a.id, a.pid);
            self.log(&format!(
                "sim {id} (pid {pid}) continues the curricula of its predecessor"
            ));
        }
        self.actors[i].awaiting_since = Some(Instant::now());
        let deadline = Instant::now() + self.actor_timeout;
        loop {
            self.poll()?;
            let a = &mut self.actors[i];
            if a.ready {
                a.ready = false;
                return Ok(true);
            }
            if a.gone || !ipc::pid_alive(a.pid) || Instant::now() >= deadline {
                a.gone = true;
                a.awaiting_since = None;
                return Ok(false);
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
        let hellos: Vec<((u32, u32), u32)> = self.hellos.drain().collect();
        for ((id, pid), envs) in hellos {
            if !ipc::pid_alive(pid) {
                continue;
            }
            let service = ActionService::open(&self.node, &self.job, id, pid).map_err(env_err)?;
            let publisher = service
                .pubsub
                .publisher_builder()
                .initial_max_slice_len(envs as usize * self.spec.action_dim)
                .create()
                .map_err(|e| env_err(format!("action publisher for sim {id}: {e:?}")))?;
            let notifier =
                ipc::notifier(&service.event, &format!("action (sim {id})")).map_err(env_err)?;
            self.actors.push(Actor {
                id,
                pid,
                envs: envs as usize,
                publisher,
                notifier,
                _service: service,
                latest: None,
                received_ns: 0,
                serve_from_ns: 0,
                groups: vec![0; envs as usize],
                distance: vec![0.0; envs as usize],
                seq_at_step: Vec::new(),
                awaiting_since: None,
                ready: false,
                gone: false,
            });
            let i = self.actors.len() - 1;
            if self.restart_actor(i)? {
                joined = true;
                let total = self.total_envs();
                self.log(&format!(
                    "sim {id} (pid {pid}) joined with {envs} envs: {} actors, {total} envs",
                    self.actors.len()
                ));
            } else {
                self.actors.pop();
                self.log(&format!(
                    "sim {id} (pid {pid}) said hello but never sent observations; dropped"
                ));
            }
        }
        Ok(joined)
    }
}
