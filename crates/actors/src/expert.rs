//! `pedigree expert`: one parent. It reads every sim actor's obs batches
//! beside the learner (zero-copy, as a second subscriber) and publishes
//! μ_E, σ_E for the envs on its terrains; the learner joins them with the
//! rollout at the end of the iteration, so the parent is never on the
//! learner's per-step path.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use pedigree_learn::checkpoint;
use pedigree_learn::EnvSpec;
use pedigree_proto::ipc::{
    read_batch, BatchMessage, ExpertCounters, LabelHeader, LabelLayout, Role, IPC_LAYOUT_VERSION,
};
use pedigree_proto::Name;
use tch::{Device, Kind, Tensor};

use crate::drops::{self, DropLog};
use crate::ipc::{self, LabelService, ObsService};
use crate::metrics::Reporter;

/// What an expert actor is told on its command line.
#[derive(Debug, Clone)]
pub struct ExpertOptions {
    /// Job (service namespace).
    pub job: Name,
    /// Index of this parent in the job's `[[experts]]`.
    pub index: u32,
    /// Its checkpoint.
    pub checkpoint: PathBuf,
    /// Job terrain indices it labels.
    pub terrains: Vec<u32>,
    /// Folder for this actor's metrics CSV.
    pub metrics_dir: Option<PathBuf>,
    /// How long to wait for the learner.
    pub connect_timeout: Duration,
}

/// Runs an expert actor until signalled or the learner goes away.
pub fn run(opts: &ExpertOptions, stop: Arc<AtomicBool>) -> Result<()> {
    tch::set_num_threads(1);
    let node = ipc::node(&format!("pedigree-expert-{}-{}", opts.job, opts.index))?;
    ipc::clean_dead_nodes();
    let obs_service = ObsService::open(&node, &opts.job, opts.connect_timeout)?;
    let attrs = obs_service.attributes.clone();
    let spec = EnvSpec {
        obs_dim: attrs.obs_dim,
        action_dim: attrs.action_dim,
        layout_hash: Some(format!("{:016x}", attrs.layout_hash)),
    };
    let loaded = checkpoint::load(&opts.checkpoint, &spec, Device::Cpu).with_context(|| {
        format!(
            "expert {}: parent checkpoint for job {}",
            opts.index, opts.job
        )
    })?;
    let policy = loaded.policy;
    let (d, a) = (spec.obs_dim, spec.action_dim);
    let subscriber = obs_service.subscriber()?;
    let listener = obs_service.listener()?;
    let labels = LabelService::open(&node, &opts.job)?;
    let publisher = labels
        .pubsub
        .publisher_builder()
        .initial_max_slice_len(
            LabelLayout {
                count: 256,
                action_dim: a,
            }
            .bytes(),
        )
        .allocation_strategy(iceoryx2::prelude::AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| anyhow!("labels publisher: {e:?}"))?;
    let notifier = ipc::notifier(&labels.event, "labels")?;
    let waitset = ipc::waitset()?;
    let _guard = waitset
        .attach_notification(&listener)
        .map_err(|e| anyhow!("wait set: {e:?}"))?;
    let mut metrics = Reporter::new(
        &node,
        &opts.job,
        Role::Expert,
        opts.index,
        opts.metrics_dir.as_deref(),
    )?;
    let (mut served, mut seen, mut label_ms) = (0u64, 0u64, 0.0f64);
    let mut drops = DropLog::default();
    eprintln!(
        "expert {} (pid {}): {} labels terrains {:?} of job {}",
        opts.index,
        std::process::id(),
        loaded.path.display(),
        opts.terrains,
        opts.job
    );
    let mut rows = Vec::new();
    let mut raw = Vec::new();
    loop {
        if stop.load(Ordering::Relaxed) {
            eprintln!("expert {}: signalled, leaving", opts.index);
            return Ok(());
        }
        metrics.counters = ExpertCounters {
            labels_served: served as f64,
            batches_seen: seen as f64,
            label_ms,
        }
        .values();
        if metrics.tick() && !ipc::pid_alive(attrs.learner_pid) {
            eprintln!(
                "expert {}: the learner (pid {}) is gone; leaving",
                opts.index, attrs.learner_pid
            );
            return Ok(());
        }
        let Some(sample) = subscriber
            .receive()
            .map_err(|e| anyhow!("obs receive: {e:?}"))?
        else {
            metrics.wait_begin();
            let r = ipc::wait_once(&waitset, &listener, Duration::from_millis(200));
            metrics.wait_end();
            r?;
            continue;
        };
        let h = *sample.user_header();
        if h.layout_hash != attrs.layout_hash {
            continue;
        }
        // Hellos and goodbyes are the learner's; a batch that cannot be
        // read is dropped (the learner logs it too), not fatal to the expert.
        let sec = match read_batch(&h, sample.payload(), d) {
            Ok(BatchMessage::Step(sec) | BatchMessage::Fresh { sections: sec, .. }) => sec,
            Ok(BatchMessage::Hello { .. } | BatchMessage::Bye | BatchMessage::Saved { .. }) => {
                continue
            }
            Err(why) => {
                let sender = h.sender();
                if let Some(n) = drops.note(&sender, Instant::now()) {
                    eprintln!(
                        "expert {}: dropping a batch of {sender}: {why}{}",
                        opts.index,
                        drops::unwritten(n)
                    );
                }
                continue;
            }
        };
        seen += 1;
        let t0 = Instant::now();
        rows.clear();
        raw.clear();
        for (i, t) in sec.terrain.iter().enumerate() {
            if opts.terrains.contains(t) {
                rows.push(i as u32);
                raw.extend_from_slice(&sec.obs[i * d..(i + 1) * d]);
            }
        }
        drop(sample);
        if rows.is_empty() {
            continue;
        }
        let k = rows.len();
        let x = Tensor::from_slice(&raw).view([k as i64, d as i64]);
        let label = policy.infer(&x);
        let out = LabelLayout {
            count: k,
            action_dim: a,
        };
        let mut s = publisher
            .loan_slice(out.bytes())
            .map_err(|e| anyhow!("labels loan: {e:?}"))?;
        {
            let (idx, mu, sigma) = out.split_mut(s.payload_mut()).map_err(|e| anyhow!(e))?;
            idx.copy_from_slice(&rows);
            copy_out(&label.mean, mu)?;
            copy_out(&label.std, sigma)?;
        }
        *s.user_header_mut() = LabelHeader {
            layout_version: IPC_LAYOUT_VERSION,
            expert: opts.index,
            actor_id: h.actor_id,
            pid: h.pid,
            seq: h.seq,
            count: k as u32,
            action_dim: a as u32,
        };
        s.send().map_err(|e| anyhow!("labels send: {e:?}"))?;
        notifier
            .notify()
            .map_err(|e| anyhow!("labels notify: {e:?}"))?;
        served += k as u64;
        label_ms = t0.elapsed().as_secs_f64() * 1e3;
        metrics.add_steps(k as f64);
    }
}

fn copy_out(t: &Tensor, out: &mut [f32]) -> Result<()> {
    let t = t.to_kind(Kind::Float).contiguous();
    if t.numel() != out.len() {
        bail!(
            "label tensor of {} values for {} slots",
            t.numel(),
            out.len()
        );
    }
    t.copy_data(out, out.len());
    Ok(())
}
