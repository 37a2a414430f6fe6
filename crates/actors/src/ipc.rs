//! iceoryx2 plumbing shared by the actors: nodes, the job's services with
//! the limits a graph of many actors needs, the layout check at connect,
//! liveness and clean-up of dead processes' resources.

use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use pedigree_proto::ipc::{service_name, ActionHeader, BatchHeader, LabelHeader, MetricsRecord};

/// The service flavour every process uses (inter-process, one thread per
/// port).
pub type Ipc = ipc::Service;

/// The factory of one stream's wake-up (event) service.
pub type EventFactory = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

/// Most sim actors (obs publishers) one job takes.
pub const MAX_SIM_ACTORS: usize = 64;
/// Subscribers of the obs stream: the learner, the experts, spare.
const MAX_OBS_SUBSCRIBERS: usize = 8;
/// Obs batches one subscriber may queue per sim actor: an expert that lags
/// this far behind loses the oldest (the learner then waits for labels
/// that never come and says so).
const OBS_BUFFER: usize = 32;

/// Starts iceoryx2 for this process: quiet unless `IOX2_LOG_LEVEL` says
/// otherwise, and with iceoryx2's own signal handling off (the actors use
/// signal-hook flags, which must see SIGINT/SIGTERM).
pub fn node(name: &str) -> Result<Node<Ipc>> {
    quiet();
    let node_name = NodeName::new(name).map_err(|e| anyhow!("node name `{name}`: {e:?}"))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| anyhow!("iceoryx2 node `{name}`: {e:?}"))
}

/// iceoryx2 logs errors only (it warns about its missing config file at
/// every start), unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}

/// A wait set that does not swallow termination signals.
pub fn waitset() -> Result<WaitSet<Ipc>> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| anyhow!("iceoryx2 wait set: {e:?}"))
}

fn name_of(job: &str, stream: &str) -> Result<ServiceName> {
    let n = service_name(job, stream);
    ServiceName::new(&n).map_err(|e| anyhow!("service name `{n}`: {e:?}"))
}

/// `CLOCK_MONOTONIC`, ns: the same clock in every process of the host.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the struct we pass and nothing else.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Whether process `pid` exists and is not a zombie.
pub fn pid_alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    if unsafe { libc::kill(pid as libc::pid_t, 0) } != 0 {
        return std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM);
    }
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the parenthesised command name.
        Ok(s) => s
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_none_or(|state| state != "Z" && state != "X"),
        Err(_) => false,
    }
}

/// Removes the shared memory and files of every dead iceoryx2 node on this
/// host (a process killed with SIGKILL leaves them behind). Returns how
/// many were cleaned.
pub fn clean_dead_nodes() -> usize {
    quiet();
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    let mut cleaned = 0;
    for view in dead {
        if view.try_remove_stale_resources().is_ok() {
            cleaned += 1;
        }
    }
    cleaned
}

/// Names of the iceoryx2 services of `job` that exist on this host.
pub fn job_services(job: &str) -> Vec<String> {
    quiet();
    let prefix = format!("pedigree/{job}/");
    let mut out = Vec::new();
    let _ = Ipc::list(Config::global_config(), |s| {
        let name = s.static_details.name().as_str().to_string();
        if name.starts_with(&prefix) {
            out.push(format!(
                "{name} ({:?})",
                s.static_details.messaging_pattern()
            ));
        }
        CallbackProgression::Continue
    });
    out.sort();
    out
}

/// What [`reap_job_services`] found and did.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Reaped {
    /// Dead nodes whose resources were removed.
    pub dead_nodes: usize,
    /// Services of the job that no live process used, removed by force
    /// (`name (pattern)`).
    pub orphans: Vec<String>,
    /// Half-made static files of the job's fixed streams (a creator killed
    /// between creating the file and writing it), removed.
    pub half_made: Vec<String>,
    /// Services of the job a live process still uses, left alone.
    pub in_use: Vec<String>,
}

impl Reaped {
    /// Whether anything was removed.
    pub fn removed_any(&self) -> bool {
        self.dead_nodes > 0 || !self.orphans.is_empty() || !self.half_made.is_empty()
    }
}

/// The streams every job has (the action streams are per actor).
const FIXED_STREAMS: [&str; 3] = ["obs", "labels", "metrics"];

/// Removes every iceoryx2 service of `job` that no live process uses, for
/// the supervisor that owns the job (the launcher when it starts and exits,
/// the worker after an attempt). Dead-node clean-up alone does not do it
/// (the kill test in `ipc/reap_tests.rs` shows both): a creator killed
/// between creating a service's static file and writing it leaves a file
/// `Service::list` skips but that blocks the name, and a cleaner killed
/// while it cleaned up a dead node leaves a dead node that iceoryx2 lets no
/// later cleaner take, with whatever it was still registered in. So: (1)
/// dead nodes are cleaned; (2)
/// each service of the job whose registered nodes are all dead (or that
/// has no dynamic part) is removed by force; (3) half-made static files of
/// the fixed streams at least `half_made_age` old are deleted.
///
/// Call it only when none of the job's processes can be starting: a
/// service between its static and its dynamic part looks orphaned.
pub fn reap_job_services(job: &str, half_made_age: Duration) -> Result<Reaped> {
    quiet();
    let config = Config::global_config();
    let mut reaped = Reaped {
        dead_nodes: clean_dead_nodes(),
        ..Reaped::default()
    };
    let prefix = format!("pedigree/{job}/");
    let mut found = Vec::new();
    Ipc::list(config, |s| {
        let name = s.static_details.name();
        if name.as_str().starts_with(&prefix) {
            let live = s.dynamic_details.as_ref().is_some_and(|d| {
                d.nodes
                    .iter()
                    .any(|n| matches!(n, NodeState::Alive(_) | NodeState::Inaccessible(_)))
            });
            found.push((
                *name,
                pattern_of(s.static_details.messaging_pattern()),
                live,
            ));
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("listing the iceoryx2 services of job {job}: {e:?}"))?;
    // A node only when something is to be removed: the launcher reaps at
    // every start and exit, and usually finds nothing.
    let mut reaper = None;
    for (name, pattern, live) in found {
        let Some(pattern) = pattern else {
            continue;
        };
        let label = format!("{} ({pattern:?})", name.as_str());
        if live {
            reaped.in_use.push(label);
            continue;
        }
        // SAFETY: no live process is registered with the service: every
        // node of its dynamic part is dead, or it has none.
        let reaper = match &mut reaper {
            Some(n) => n,
            None => reaper.insert(node("pedigree-reaper")?),
        };
        match unsafe { reaper.force_remove_service(&name, pattern) } {
            Ok(true) => reaped.orphans.push(label),
            Ok(false) => {}
            Err(e) => bail!("removing the orphaned iceoryx2 service {label}: {e:?}"),
        }
    }
    for stream in FIXED_STREAMS {
        let name = name_of(job, stream)?;
        for pattern in [MessagingPattern::PublishSubscribe, MessagingPattern::Event] {
            let path = static_service_file(config, &name, pattern);
            if remove_if_half_made(&path, half_made_age)
                .with_context(|| format!("half-made service file {}", path.display()))?
            {
                reaped
                    .half_made
                    .push(format!("{} ({pattern:?})", name.as_str()));
            }
        }
    }
    Ok(reaped)
}

/// The pattern a service was created with (`None`: one this version of
/// pedigree never creates).
fn pattern_of(
    p: &iceoryx2::service::static_config::messaging_pattern::MessagingPattern,
) -> Option<MessagingPattern> {
    use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as Static;
    match p {
        Static::PublishSubscribe(_) => Some(MessagingPattern::PublishSubscribe),
        Static::Event(_) => Some(MessagingPattern::Event),
        Static::RequestResponse(_) => Some(MessagingPattern::RequestResponse),
        Static::Blackboard(_) => Some(MessagingPattern::Blackboard),
        _ => None,
    }
}

/// Where iceoryx2 keeps the static description of `name` (its file name is
/// the service hash, as iceoryx2 computes it).
fn static_service_file(
    config: &Config,
    name: &ServiceName,
    pattern: MessagingPattern,
) -> std::path::PathBuf {
    use iceoryx2::service::service_hash::ServiceHash;
    type Hasher = <Ipc as iceoryx2::service::Service>::ServiceNameHasher;
    let hash = ServiceHash::new::<Hasher>(name, pattern);
    let global = &config.global;
    std::path::PathBuf::from(global.service_dir().to_string()).join(format!(
        "{}{}{}",
        global.prefix,
        hash.as_str(),
        global.service.static_config_storage_suffix
    ))
}

/// Deletes `path` when it is a static service file still writable by its
/// owner (iceoryx2 makes it read-only once it is written: a writable one
/// was left by a creator that died) and at least `min_age` old.
fn remove_if_half_made(path: &std::path::Path, min_age: Duration) -> std::io::Result<bool> {
    use std::os::unix::fs::PermissionsExt;
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(e),
    };
    let writable = meta.permissions().mode() & 0o200 != 0;
    let age = meta.modified()?.elapsed().unwrap_or(Duration::ZERO);
    if !writable || age < min_age {
        return Ok(false);
    }
    match std::fs::remove_file(path) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(e),
    }
}

/// What the learner declares on the obs service and every actor checks.
#[derive(Debug, Clone, PartialEq)]
pub struct JobAttributes {
    /// Observation layout hash, 16 hex digits.
    pub layout_hash: u64,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub action_dim: usize,
    /// The learner's pid (actors leave when it is gone).
    pub learner_pid: u32,
    /// The job file (attached sims read the env from it).
    pub config: String,
    /// The job folder (attached sims write their metrics under it).
    pub dir: String,
}

const ATTRS: [&str; 6] = [
    "layout_hash",
    "obs_dim",
    "action_dim",
    "learner_pid",
    "config",
    "dir",
];

impl JobAttributes {
    fn specifier(&self) -> Result<AttributeSpecifier> {
        let values = [
            format!("{:016x}", self.layout_hash),
            self.obs_dim.to_string(),
            self.action_dim.to_string(),
            self.learner_pid.to_string(),
            self.config.clone(),
            self.dir.clone(),
        ];
        let mut spec = AttributeSpecifier::new();
        for (k, v) in ATTRS.iter().zip(values) {
            let key =
                AttributeKey::new(k.as_bytes()).map_err(|e| anyhow!("attribute {k}: {e:?}"))?;
            let value = AttributeValue::new(v.as_bytes())
                .map_err(|e| anyhow!("attribute {k} = `{v}` (at most 256 bytes): {e:?}"))?;
            spec = spec
                .define(&key, &value)
                .map_err(|e| anyhow!("attribute {k}: {e:?}"))?;
        }
        Ok(spec)
    }

    fn read(set: &AttributeSet, job: &str) -> Result<JobAttributes> {
        let get = |k: &str| -> Result<String> {
            let key = AttributeKey::new(k.as_bytes()).map_err(|e| anyhow!("{e:?}"))?;
            set.key_value(&key, 0)
                .map(|v| String::from_utf8_lossy(v.as_bytes()).into_owned())
                .ok_or_else(|| anyhow!("job {job}: the obs service lacks the attribute `{k}` (not a pedigree learner, or another version)"))
        };
        let num = |k: &str| -> Result<u64> {
            let v = get(k)?;
            v.parse()
                .map_err(|_| anyhow!("job {job}: attribute {k} = `{v}` is not a number"))
        };
        let hash = get("layout_hash")?;
        Ok(JobAttributes {
            layout_hash: u64::from_str_radix(&hash, 16)
                .map_err(|_| anyhow!("job {job}: attribute layout_hash = `{hash}`"))?,
            obs_dim: num("obs_dim")? as usize,
            action_dim: num("action_dim")? as usize,
            learner_pid: num("learner_pid")? as u32,
            config: get("config")?,
            dir: get("dir")?,
        })
    }

    /// Refuses a process whose layout differs from the job's, naming both.
    pub fn check(
        &self,
        job: &str,
        layout_hash: u64,
        obs_dim: usize,
        action_dim: usize,
    ) -> Result<()> {
        if self.layout_hash != layout_hash
            || self.obs_dim != obs_dim
            || self.action_dim != action_dim
        {
            bail!(
                "refused by job {job}: observation layout mismatch: this process has layout hash {layout_hash:016x} ({obs_dim} obs → {action_dim} actions), the job's learner has {:016x} ({} obs → {} actions)",
                self.layout_hash,
                self.obs_dim,
                self.action_dim
            );
        }
        Ok(())
    }
}

/// The obs stream of a job: pub/sub of batches plus its wake-up event.
pub struct ObsService {
    /// Pub/sub factory.
    pub pubsub: PubSubFactory<Ipc, [u8], BatchHeader>,
    /// Event factory.
    pub event: EventFactory,
    /// What the learner declared.
    pub attributes: JobAttributes,
}

fn obs_builder(
    node: &Node<Ipc>,
    job: &str,
) -> Result<iceoryx2::service::builder::publish_subscribe::Builder<[u8], BatchHeader, Ipc>> {
    Ok(node
        .service_builder(&name_of(job, "obs")?)
        .publish_subscribe::<[u8]>()
        .user_header::<BatchHeader>()
        .payload_alignment(Alignment::new(8).expect("8 is a power of two"))
        .max_publishers(MAX_SIM_ACTORS)
        .max_subscribers(MAX_OBS_SUBSCRIBERS)
        .subscriber_max_buffer_size(OBS_BUFFER)
        .subscriber_max_borrowed_samples(4)
        .history_size(0)
        .enable_safe_overflow(true))
}

fn event_service(node: &Node<Ipc>, job: &str, stream: &str) -> Result<EventFactory> {
    node.service_builder(&name_of(job, stream)?)
        .event()
        .max_notifiers(MAX_SIM_ACTORS + 4)
        .max_listeners(MAX_OBS_SUBSCRIBERS)
        .open_or_create()
        .map_err(|e| anyhow!("job {job}: event service {stream}: {e:?}"))
}

impl ObsService {
    /// The learner's side: creates the job's obs stream, declaring its
    /// layout. Fails when another learner of the same job is running.
    pub fn create(node: &Node<Ipc>, job: &str, attributes: JobAttributes) -> Result<ObsService> {
        let pubsub = obs_builder(node, job)?
            .create_with_attributes(&attributes.specifier()?)
            .map_err(|e| {
                anyhow!("job {job}: cannot create its obs service ({e:?}); is another learner of this job running? (`pedigree ipc ls --job {job}`)")
            })?;
        Ok(ObsService {
            pubsub,
            event: event_service(node, job, "obs")?,
            attributes,
        })
    }

    /// An actor's side: waits up to `timeout` for the learner to create the
    /// stream, then reads and returns its attributes.
    pub fn open(node: &Node<Ipc>, job: &str, timeout: Duration) -> Result<ObsService> {
        let deadline = Instant::now() + timeout;
        loop {
            match obs_builder(node, job)?.open() {
                Ok(pubsub) => {
                    let attributes = JobAttributes::read(pubsub.attributes(), job)?;
                    return Ok(ObsService {
                        pubsub,
                        event: event_service(node, job, "obs")?,
                        attributes,
                    });
                }
                Err(e) => {
                    if Instant::now() >= deadline {
                        bail!("job {job}: no learner appeared within {timeout:?} (opening pedigree/{job}/obs: {e:?})");
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        }
    }

    /// A publisher for batches of up to `bytes` bytes.
    pub fn publisher(&self, bytes: usize) -> Result<Publisher<Ipc, [u8], BatchHeader>> {
        self.pubsub
            .publisher_builder()
            .initial_max_slice_len(bytes)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| anyhow!("obs publisher: {e:?}"))
    }

    /// A subscriber of every actor's batches.
    pub fn subscriber(&self) -> Result<Subscriber<Ipc, [u8], BatchHeader>> {
        self.pubsub
            .subscriber_builder()
            .buffer_size(OBS_BUFFER)
            .create()
            .map_err(|e| anyhow!("obs subscriber: {e:?}"))
    }

    /// The wake-up side.
    pub fn notifier(&self) -> Result<Notifier<Ipc>> {
        notifier(&self.event, "obs")
    }

    /// The waiting side.
    pub fn listener(&self) -> Result<Listener<Ipc>> {
        listener(&self.event, "obs")
    }
}

/// One sim actor's action stream (learner → that actor).
pub struct ActionService {
    /// Pub/sub factory.
    pub pubsub: PubSubFactory<Ipc, [f32], ActionHeader>,
    /// Event factory.
    pub event: EventFactory,
}

impl ActionService {
    /// Opens (or creates) the action stream of actor `id` incarnation `pid`.
    pub fn open(node: &Node<Ipc>, job: &str, id: u32, pid: u32) -> Result<ActionService> {
        let stream = pedigree_proto::ipc::actions_stream(id, pid);
        let pubsub = node
            .service_builder(&name_of(job, &stream)?)
            .publish_subscribe::<[f32]>()
            .user_header::<ActionHeader>()
            .max_publishers(1)
            .max_subscribers(2)
            .subscriber_max_buffer_size(4)
            .history_size(0)
            .open_or_create()
            .map_err(|e| anyhow!("job {job}: action service {stream}: {e:?}"))?;
        Ok(ActionService {
            pubsub,
            event: event_service(node, job, &stream)?,
        })
    }
}

/// The labels stream (experts → learner).
pub struct LabelService {
    /// Pub/sub factory.
    pub pubsub: PubSubFactory<Ipc, [u8], LabelHeader>,
    /// Event factory.
    pub event: EventFactory,
}

impl LabelService {
    /// Opens (or creates) the job's labels stream.
    pub fn open(node: &Node<Ipc>, job: &str) -> Result<LabelService> {
        let pubsub = node
            .service_builder(&name_of(job, "labels")?)
            .publish_subscribe::<[u8]>()
            .user_header::<LabelHeader>()
            .payload_alignment(Alignment::new(8).expect("8 is a power of two"))
            .max_publishers(16)
            .max_subscribers(2)
            .subscriber_max_buffer_size(256)
            .history_size(0)
            .open_or_create()
            .map_err(|e| anyhow!("job {job}: labels service: {e:?}"))?;
        Ok(LabelService {
            pubsub,
            event: event_service(node, job, "labels")?,
        })
    }
}

/// The metrics stream (every process → `pedigree top`).
pub fn metrics_service(
    node: &Node<Ipc>,
    job: &str,
) -> Result<PubSubFactory<Ipc, MetricsRecord, ()>> {
    node.service_builder(&name_of(job, "metrics")?)
        .publish_subscribe::<MetricsRecord>()
        .max_publishers(MAX_SIM_ACTORS + 24)
        .max_subscribers(8)
        .subscriber_max_buffer_size(256)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| anyhow!("job {job}: metrics service: {e:?}"))
}

/// A notifier of `event`; `what` names the stream in errors.
pub fn notifier(event: &EventFactory, what: &str) -> Result<Notifier<Ipc>> {
    event
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("{what} notifier: {e:?}"))
}

/// A listener of `event`; `what` names the stream in errors.
pub fn listener(event: &EventFactory, what: &str) -> Result<Listener<Ipc>> {
    event
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("{what} listener: {e:?}"))
}

/// Sleeps on `waitset` (to which `listener` is attached) until a wake-up
/// or `timeout`, then drains the listener; the caller loops on `receive`.
pub fn wait_once(
    waitset: &WaitSet<Ipc>,
    listener: &Listener<Ipc>,
    timeout: Duration,
) -> Result<()> {
    waitset
        .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout)
        .map_err(|e| anyhow!("wait set: {e:?}"))?;
    drain(listener)
}

/// Drains a listener's pending wake-ups (events coalesce; the caller then
/// loops on `receive`).
pub fn drain(listener: &Listener<Ipc>) -> Result<()> {
    listener
        .try_wait(|_| {})
        .map_err(|e| anyhow!("event listener: {e:?}"))
        .context("draining wake-ups")?;
    Ok(())
}

#[cfg(test)]
mod reap_tests;
