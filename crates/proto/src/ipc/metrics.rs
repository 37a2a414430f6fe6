//! The metrics record every process publishes once a second, and the
//! role-specific counters in it.

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// A process's role in the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Role {
    /// `pedigree sim`.
    Sim = 0,
    /// `pedigree expert`.
    Expert = 1,
    /// `pedigree learn`.
    Learner = 2,
    /// `pedigree launch`.
    Launcher = 3,
}

impl Role {
    /// Parses the record field.
    pub fn from_u32(v: u32) -> Option<Role> {
        Some(match v {
            0 => Role::Sim,
            1 => Role::Expert,
            2 => Role::Learner,
            3 => Role::Launcher,
            _ => return None,
        })
    }

    /// Lower-case name (file names, tables).
    pub fn name(self) -> &'static str {
        match self {
            Role::Sim => "sim",
            Role::Expert => "expert",
            Role::Learner => "learner",
            Role::Launcher => "launcher",
        }
    }

    /// The role-specific counters of [`MetricsRecord::counters`], in order:
    /// the one list their CSV columns, `pedigree top` and the Prometheus
    /// endpoint all read.
    pub fn counters(self) -> &'static [CounterSpec] {
        match self {
            Role::Sim => SIM_COUNTERS,
            Role::Expert => EXPERT_COUNTERS,
            Role::Learner => LEARNER_COUNTERS,
            Role::Launcher => LAUNCHER_COUNTERS,
        }
    }
}

/// Declares one role's counters once: a struct with a named field per
/// counter (what the process writes), its [`CounterSpec`] list (what the
/// CSV, `pedigree top` and Prometheus read), in the record's order.
macro_rules! role_counters {
    ($(#[doc = $doc:literal])* $Struct:ident, $LIST:ident {
        $( $field:ident: $kind:ident($metric:literal, $help:literal) $(* $scale:literal)?, )*
    }) => {
        $(#[doc = $doc])*
        #[derive(Debug, Clone, Copy, Default, PartialEq)]
        pub struct $Struct {
            $( #[doc = $help] pub $field: f64, )*
        }

        impl $Struct {
            /// The record's counters: these in order, zeros after.
            pub fn values(&self) -> [f64; METRIC_COUNTERS] {
                let named = [$(self.$field),*];
                let mut all = [0.0; METRIC_COUNTERS];
                all[..named.len()].copy_from_slice(&named);
                all
            }
        }

        const $LIST: &[CounterSpec] = &[
            $( CounterSpec::$kind(stringify!($field), $metric, $help)$(.scaled($scale))?, )*
        ];
    };
}

role_counters! {
    /// A sim actor's counters.
    SimCounters, SIM_COUNTERS {
        envs: gauge("pedigree_sim_envs", "Envs this sim actor steps."),
        resets: total("pedigree_sim_resets_total", "Episodes reset."),
        nan_resets: total(
            "pedigree_sim_nan_resets_total",
            "Episodes reset after a non-finite physics state."
        ),
        fetches: total("pedigree_sim_fetches_total", "Treats fetched."),
        mean_d: gauge(
            "pedigree_sim_mean_distance_meters",
            "Mean curriculum distance of this actor's envs, m."
        ),
        seq: total("pedigree_sim_batches_total", "Batches sent to the learner."),
    }
}

role_counters! {
    /// An expert actor's counters.
    ExpertCounters, EXPERT_COUNTERS {
        labels_served: total("pedigree_expert_labels_total", "Envs labelled."),
        batches_seen: total("pedigree_expert_batches_seen_total", "Obs batches read."),
        label_ms: gauge("pedigree_expert_label_seconds", "Time to label the last batch, s.") * 1e-3,
    }
}

role_counters! {
    /// The learner's counters.
    LearnerCounters, LEARNER_COUNTERS {
        iteration: gauge("pedigree_learner_iteration", "Iterations done."),
        envs: gauge("pedigree_learner_envs", "Envs in the last iteration."),
        actors: gauge("pedigree_learner_actors", "Sim actors (lanes) joined."),
        bc_weight: gauge("pedigree_learner_bc_weight", "The BC weight w_i."),
        lr: gauge("pedigree_learner_learning_rate", "Learning rate in force."),
        loss_surrogate: gauge(
            "pedigree_learner_loss_surrogate",
            "PPO's clipped surrogate loss."
        ),
        loss_bc_mu: gauge("pedigree_learner_loss_bc_mu", "BC loss on the parents' means."),
        loss_value: gauge("pedigree_learner_loss_value", "Value loss."),
    }
}

role_counters! {
    /// The launcher's counters.
    LauncherCounters, LAUNCHER_COUNTERS {
        children: gauge("pedigree_launcher_children", "Child processes alive."),
        restarts: total(
            "pedigree_launcher_restarts_total",
            "Restarts of crashed sim and expert actors."
        ),
    }
}

/// One role-specific counter of a [`MetricsRecord`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CounterSpec {
    /// Its column in `metrics/<role>-<id>.csv` and its name in `pedigree top`.
    pub name: &'static str,
    /// Its Prometheus name (units in the name, `_total` for a count).
    pub metric: &'static str,
    /// A count that only grows (a Prometheus counter), else a gauge.
    pub total: bool,
    /// What the record's value is multiplied by for `metric` (ms → s).
    pub scale: f64,
    /// Its Prometheus `# HELP` text.
    pub help: &'static str,
}

impl CounterSpec {
    const fn gauge(name: &'static str, metric: &'static str, help: &'static str) -> CounterSpec {
        CounterSpec {
            name,
            metric,
            total: false,
            scale: 1.0,
            help,
        }
    }

    const fn total(name: &'static str, metric: &'static str, help: &'static str) -> CounterSpec {
        CounterSpec {
            total: true,
            ..CounterSpec::gauge(name, metric, help)
        }
    }

    const fn scaled(self, scale: f64) -> CounterSpec {
        CounterSpec { scale, ..self }
    }
}

/// Counters per record.
pub const METRIC_COUNTERS: usize = 8;

/// One process's metrics of the last second, published once a second.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("pedigree::MetricsRecord")]
pub struct MetricsRecord {
    /// [`IPC_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// A [`Role`].
    pub role: u32,
    /// Actor id within the role.
    pub id: u32,
    /// Process id.
    pub pid: u32,
    /// Wall-clock time, ms since the Unix epoch.
    pub unix_ms: u64,
    /// Env steps (sim), labels (expert) or env steps served (learner) per s.
    pub steps_per_s: f64,
    /// Batch round trip p50, µs (sim: publish → actions, less the learner's
    /// service time; learner: receive → send).
    pub rtt_p50_us: f64,
    /// Batch round trip p99, µs.
    pub rtt_p99_us: f64,
    /// Fraction of the second spent working.
    pub work_frac: f64,
    /// Fraction spent waiting.
    pub wait_frac: f64,
    /// CPU use, % of one core.
    pub cpu_pct: f64,
    /// Resident memory, MiB.
    pub rss_mib: f64,
    /// Role-specific counters, named by [`Role::counters`].
    pub counters: [f64; METRIC_COUNTERS],
}
