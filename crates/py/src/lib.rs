//! `pedigree._pedigree`, the Rust half of the Python package `pedigree`:
//! the simulator's [`VecEnv`] stepped from Python with the GIL released,
//! writing straight into numpy arrays the caller owns. The Gymnasium API
//! around it is Python (`python/pedigree/_vector.py`); no physics,
//! observation or reward code lives on that side.

use std::path::Path;
use std::time::Instant;

use numpy::{PyArray2, PyReadonlyArray2, PyReadonlyArray3, PyReadwriteArray1, PyReadwriteArray2};
use pedigree_proto::{EnvConfig, TerrainGenome, TrainConfig};
use pedigree_sim::{StepBuffers, StepOutputs, VecEnv};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

create_exception!(
    _pedigree,
    PedigreeError,
    PyValueError,
    "A config, robot or argument pedigree refuses; the message is pedigree's own."
);

fn err(message: impl std::fmt::Display) -> PyErr {
    PedigreeError::new_err(message.to_string())
}

/// The env config that `config` names: `None` is the embedded default; an
/// existing file is an env config, or a job config whose `[env]` is taken;
/// anything else must be TOML text of one of the two.
fn load_config(config: Option<&str>) -> Result<EnvConfig, String> {
    let Some(config) = config else {
        return Ok(EnvConfig::default());
    };
    let path = Path::new(config);
    if path.is_file() {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        return if is_job(&text) {
            TrainConfig::from_file(path).map(|job| job.env)
        } else {
            EnvConfig::from_file(path)
        }
        .map_err(|e| e.to_string());
    }
    if !config.contains('=') && !config.contains('[') {
        return Err(format!(
            "config `{config}` is neither a file nor TOML text (no such file)"
        ));
    }
    let origin = Path::new("<config string>");
    if is_job(config) {
        TrainConfig::from_toml_str(config, origin).map(|job| job.env)
    } else {
        EnvConfig::from_toml_str(config, origin)
    }
    .map_err(|e| e.to_string())
}

/// A job config has an `[env]` table; an env config never does.
fn is_job(text: &str) -> bool {
    toml::from_str::<toml::Table>(text).is_ok_and(|t| t.contains_key("env"))
}

/// `config` with the caller's overrides.
fn configure(
    config: Option<&str>,
    num_envs: Option<usize>,
    terrains: Option<Vec<String>>,
    seed: Option<u64>,
) -> Result<EnvConfig, String> {
    let mut cfg = load_config(config)?;
    if let Some(n) = num_envs {
        cfg.num_envs = n;
    }
    if let Some(seed) = seed {
        cfg.seed = seed;
    }
    if let Some(terrains) = terrains {
        cfg.terrains = terrains
            .iter()
            .map(|t| {
                t.parse::<TerrainGenome>()
                    .map_err(|e| format!("terrain `{t}`: {e}"))
            })
            .collect::<Result<_, _>>()?;
    }
    // Fields are checked again with the overrides in: a bad one is the
    // caller's argument or the config's, so both are named.
    let origin = match config {
        None => "the default config",
        Some(c) if Path::new(c).is_file() => c,
        Some(_) => "<config string>",
    };
    cfg.validate().map_err(|e| {
        e.in_file(format!("{origin} (with the arguments given)"))
            .to_string()
    })?;
    Ok(cfg)
}

/// A batch of pup envs, as the Python `VectorEnv` drives it.
#[pyclass(module = "pedigree._pedigree")]
pub struct Sim {
    env: VecEnv,
    /// The epoch of the last restart: an unseeded reset takes the next one.
    epoch: u64,
}

/// `array` (a numpy array's contiguous data), if it holds `len` values;
/// else an error naming the argument.
fn slice_mut<'a, T>(array: &'a mut [T], name: &str, len: usize) -> PyResult<&'a mut [T]> {
    if array.len() != len {
        return Err(err(format!(
            "`{name}` holds {} values, {len} expected",
            array.len()
        )));
    }
    Ok(array)
}

#[pymethods]
impl Sim {
    /// Builds the envs of `config` (see `load_config`) with the overrides.
    #[new]
    #[pyo3(signature = (config=None, num_envs=None, terrains=None, seed=None, threads=1))]
    fn new(
        py: Python<'_>,
        config: Option<&str>,
        num_envs: Option<usize>,
        terrains: Option<Vec<String>>,
        seed: Option<u64>,
        threads: usize,
    ) -> PyResult<Sim> {
        let cfg = configure(config, num_envs, terrains, seed).map_err(err)?;
        let mut env = py.detach(|| VecEnv::new(cfg)).map_err(err)?;
        env.set_threads(threads);
        Ok(Sim { env, epoch: 0 })
    }

    /// Envs in the batch.
    #[getter]
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }

    /// Observation size.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }

    /// Action size (one target offset per joint).
    #[getter]
    fn action_dim(&self) -> usize {
        self.env.action_dim()
    }

    /// The observation layout's hash, as checkpoints record it.
    #[getter]
    fn layout_hash(&self) -> u64 {
        self.env.layout().hash()
    }

    /// The observation layout: `(name, offset, length, scale)` per field.
    #[getter]
    fn layout(&self) -> Vec<(String, usize, usize, f32)> {
        self.env
            .layout()
            .fields()
            .into_iter()
            .map(|f| (f.name.to_string(), f.offset, f.len, f.scale))
            .collect()
    }

    /// The joints, in action order.
    #[getter]
    fn joints(&self) -> Vec<String> {
        self.env
            .robot()
            .joints
            .iter()
            .map(|j| j.name.clone())
            .collect()
    }

    /// The terrains, as `kind:difficulty:seed`, in the order of `terrain` ids.
    #[getter]
    fn terrains(&self) -> Vec<String> {
        self.env
            .config()
            .terrains
            .iter()
            .map(|g| g.to_string())
            .collect()
    }

    /// Seconds of simulated time per step.
    #[getter]
    fn policy_dt(&self) -> f32 {
        self.env.config().policy_dt()
    }

    /// Steps before an episode is truncated.
    #[getter]
    fn episode_steps(&self) -> u32 {
        self.env.config().episode_steps()
    }

    /// Actions are clipped to ±this.
    #[getter]
    fn action_clip(&self) -> f32 {
        self.env.config().robot.action_clip
    }

    /// The full config, as TOML.
    #[getter]
    fn config_toml(&self) -> PyResult<String> {
        toml::to_string(self.env.config()).map_err(err)
    }

    /// Starts every episode afresh and writes the observations into `obs`
    /// (`[num_envs, obs_dim]` float32). With a seed the envs are rebuilt
    /// from it, so the same seed gives the same episodes (curricula start
    /// at `d_init`); without one they restart with the next epoch and keep
    /// their curriculum distances.
    /// Terrain ids (`terrain`, uint32) are written too.
    #[pyo3(signature = (obs, terrain, seed=None))]
    fn reset(
        &mut self,
        py: Python<'_>,
        mut obs: PyReadwriteArray2<'_, f32>,
        mut terrain: PyReadwriteArray1<'_, u32>,
        seed: Option<u64>,
    ) -> PyResult<()> {
        let (b, d) = (self.env.num_envs(), self.env.obs_dim());
        let obs = slice_mut(obs.as_slice_mut().map_err(err)?, "obs", b * d)?;
        let terrain = slice_mut(terrain.as_slice_mut().map_err(err)?, "terrain", b)?;
        let env = &mut self.env;
        let epoch = &mut self.epoch;
        py.detach(|| {
            match seed {
                Some(seed) => {
                    env.reseed(seed)?;
                    *epoch = 0;
                }
                None => {
                    *epoch += 1;
                    env.restart(*epoch);
                }
            }
            for (id, e) in terrain.iter_mut().zip(env.envs()) {
                *id = e.terrain_id();
            }
            env.observe(obs)
        })
        .map_err(err)
    }

    /// Steps every env with `actions` (`[num_envs, action_dim]` float32)
    /// and writes the results into the arrays given: observations after
    /// automatic resets, rewards, terminated and truncated flags (uint8),
    /// terrain ids, and the observations before the reset of the envs whose
    /// episode ended (rows of the others are left as they were). Returns
    /// the step's treats fetched, episodes ended and non-finite resets.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: PyReadonlyArray2<'_, f32>,
        mut obs: PyReadwriteArray2<'_, f32>,
        mut reward: PyReadwriteArray1<'_, f32>,
        mut terminated: PyReadwriteArray1<'_, u8>,
        mut truncated: PyReadwriteArray1<'_, u8>,
        mut terrain: PyReadwriteArray1<'_, u32>,
        mut final_obs: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<(u32, u32, u32)> {
        let (b, d, a) = (
            self.env.num_envs(),
            self.env.obs_dim(),
            self.env.action_dim(),
        );
        let shape = actions.as_array().shape().to_vec();
        if shape != [b, a] {
            return Err(err(format!(
                "actions of shape {shape:?}, ({b}, {a}) expected"
            )));
        }
        let actions = actions.as_slice().map_err(err)?;
        let out = StepBuffers {
            obs: slice_mut(obs.as_slice_mut().map_err(err)?, "obs", b * d)?,
            reward: slice_mut(reward.as_slice_mut().map_err(err)?, "reward", b)?,
            terminated: slice_mut(terminated.as_slice_mut().map_err(err)?, "terminated", b)?,
            truncated: slice_mut(truncated.as_slice_mut().map_err(err)?, "truncated", b)?,
            terrain_id: slice_mut(terrain.as_slice_mut().map_err(err)?, "terrain", b)?,
            final_obs: Some(slice_mut(
                final_obs.as_slice_mut().map_err(err)?,
                "final_obs",
                b * d,
            )?),
        };
        let env = &mut self.env;
        let s = py.detach(|| env.step(actions, out)).map_err(err)?;
        Ok((s.fetches, s.episodes_ended, s.nan_resets))
    }

    /// Each env's curriculum distance `d`, m.
    fn distances(&self) -> Vec<f32> {
        self.per_env(|e| e.curriculum().distance())
    }

    /// Each env's treats fetched in its last finished episode.
    fn last_episode_fetches(&self) -> Vec<u32> {
        self.per_env(|e| e.stats().last_episode_fetches)
    }

    /// Why each env's last finished episode ended (`"time_limit"`,
    /// `"base_contact"`, …; `None` before its first).
    fn last_episode_ends(&self) -> Vec<Option<&'static str>> {
        self.per_env(|e| e.stats().last_episode_end.map(|end| end.name()))
    }

    /// Each env's treats fetched in the episode so far.
    fn episode_fetches(&self) -> Vec<u32> {
        self.per_env(|e| e.curriculum().fetched_this_episode())
    }
}

impl Sim {
    fn per_env<T>(&self, f: impl Fn(&pedigree_sim::PupEnv) -> T) -> Vec<T> {
        self.env.envs().iter().map(f).collect()
    }
}

/// `[steps, num_envs, action_dim]` actions as one flat row per step.
fn steps_of(actions: &PyReadonlyArray3<'_, f32>) -> Vec<Vec<f32>> {
    actions
        .as_array()
        .outer_iter()
        .map(|step| step.iter().copied().collect())
        .collect()
}

/// The Rust side of a rollout, for comparing with Python's: builds the
/// envs as `Sim` does, seeded resets with `seed`, and steps them with
/// `actions` (`[steps, num_envs, action_dim]`). Returns the observations,
/// `[steps + 1, num_envs × obs_dim]`.
#[pyfunction]
#[pyo3(signature = (actions, config=None, num_envs=None, terrains=None, seed=0))]
fn rust_rollout<'py>(
    py: Python<'py>,
    actions: PyReadonlyArray3<'_, f32>,
    config: Option<&str>,
    num_envs: Option<usize>,
    terrains: Option<Vec<String>>,
    seed: u64,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let cfg = configure(config, num_envs, terrains, Some(seed)).map_err(err)?;
    let steps = steps_of(&actions);
    let rows = py
        .detach(|| -> Result<Vec<Vec<f32>>, pedigree_sim::SimError> {
            let mut env = VecEnv::new(cfg)?;
            let mut out = StepOutputs::for_env(&env);
            env.observe(&mut out.obs)?;
            let mut rows = vec![out.obs.clone()];
            for step in &steps {
                env.step(step, out.buffers())?;
                rows.push(out.obs.clone());
            }
            Ok(rows)
        })
        .map_err(err)?;
    PyArray2::from_vec2(py, &rows).map_err(err)
}

/// Env steps per second of the Rust `VecEnv` alone, stepping `steps` times
/// with actions drawn once up front (the yardstick of the Python benchmark).
#[pyfunction]
#[pyo3(signature = (actions, config=None, num_envs=None, terrains=None, seed=0, threads=1))]
fn rust_steps_per_second(
    py: Python<'_>,
    actions: PyReadonlyArray3<'_, f32>,
    config: Option<&str>,
    num_envs: Option<usize>,
    terrains: Option<Vec<String>>,
    seed: u64,
    threads: usize,
) -> PyResult<f64> {
    let cfg = configure(config, num_envs, terrains, Some(seed)).map_err(err)?;
    let steps = steps_of(&actions);
    py.detach(|| -> Result<f64, pedigree_sim::SimError> {
        let mut env = VecEnv::new(cfg)?;
        env.set_threads(threads);
        let mut out = StepOutputs::for_env(&env);
        let start = Instant::now();
        for step in &steps {
            env.step(step, out.buffers())?;
        }
        Ok((steps.len() * env.num_envs()) as f64 / start.elapsed().as_secs_f64())
    })
    .map_err(err)
}

/// The module `pedigree._pedigree`.
#[pymodule]
fn _pedigree(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Sim>()?;
    m.add_function(wrap_pyfunction!(rust_rollout, m)?)?;
    m.add_function(wrap_pyfunction!(rust_steps_per_second, m)?)?;
    m.add("PedigreeError", m.py().get_type::<PedigreeError>())?;
    Ok(())
}
