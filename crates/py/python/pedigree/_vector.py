"""The pup and its terrains as Gymnasium environments.

Everything an env does happens in Rust (``pedigree._pedigree.Sim``, which
wraps ``pedigree_sim::VecEnv``): physics, observations, rewards, terrains,
curricula and automatic resets. This module only gives it Gymnasium's API,
with preallocated numpy buffers that Rust writes into with the GIL released.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Union

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ._pedigree import Sim

ConfigLike = Optional[Union[str, "os.PathLike[str]"]]


def _config_arg(config: ConfigLike) -> Optional[str]:
    return None if config is None else str(config)


class _Buffers:
    """What one step writes: Rust fills these arrays in place."""

    def __init__(self, num_envs: int, obs_dim: int):
        self.obs = np.zeros((num_envs, obs_dim), dtype=np.float32)
        self.final_obs = np.zeros((num_envs, obs_dim), dtype=np.float32)
        self.reward = np.zeros(num_envs, dtype=np.float32)
        # uint8 for Rust, viewed as bool (no copy) for Gymnasium.
        self.terminated = np.zeros(num_envs, dtype=np.uint8)
        self.truncated = np.zeros(num_envs, dtype=np.uint8)
        self.terrain = np.zeros(num_envs, dtype=np.uint32)


class PupVectorEnv(VectorEnv):
    """``num_envs`` pups stepped together, each on one of ``terrains``
    (assigned round-robin), as a Gymnasium >= 1.0 vector env.

    Episodes reset automatically in the step that ends them
    (``AutoresetMode.SAME_STEP``): that step returns the first observation of
    the next episode, and ``info["final_obs"]`` holds the last one of the
    ended episode (an object array, ``None`` where no episode ended, with the
    mask ``info["_final_obs"]``). ``info`` also carries per env the
    curriculum distance ``distance`` (m), the treats fetched so far this
    episode ``fetches``, and the ``terrain`` index into :attr:`terrains`.
    ``info["final_info"]`` holds each ended episode's ``fetches`` and why it
    ``end``-ed: ``"time_limit"`` (a truncation), or the termination
    ``"fell"``, ``"off_map"``, ``"tilt"``, ``"base_contact"``, ``"knee"`` or
    ``"non_finite"`` (the first that held).

    ``copy=False`` returns the env's own buffers, which the next step
    overwrites; the default returns copies, like Gymnasium's own vector envs.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        config: ConfigLike = None,
        num_envs: Optional[int] = None,
        terrains: Optional[Sequence[str]] = None,
        seed: Optional[int] = None,
        threads: int = 1,
        copy: bool = True,
    ):
        self.sim = Sim(
            _config_arg(config),
            num_envs,
            None if terrains is None else [str(t) for t in terrains],
            seed,
            threads,
        )
        self.num_envs = self.sim.num_envs
        self.copy = copy
        self.render_mode = None
        clip = np.float32(self.sim.action_clip)
        self.single_observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(self.sim.obs_dim,), dtype=np.float32
        )
        self.single_action_space = gym.spaces.Box(
            -clip, clip, shape=(self.sim.action_dim,), dtype=np.float32
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._buf = _Buffers(self.num_envs, self.sim.obs_dim)
        self._all = np.ones(self.num_envs, dtype=bool)

    # What Python users read off the layout.
    @property
    def layout(self) -> list[tuple[str, int, int, float]]:
        """The observation layout: ``(name, offset, length, scale)`` per field."""
        return self.sim.layout

    @property
    def layout_hash(self) -> int:
        """The layout's hash, as checkpoints of this robot record it."""
        return self.sim.layout_hash

    @property
    def terrains(self) -> list[str]:
        """The terrains, as ``kind:difficulty:seed``, indexed by ``info["terrain"]``."""
        return self.sim.terrains

    @property
    def joints(self) -> list[str]:
        """The robot's joints, in action order."""
        return self.sim.joints

    def _out(self, array: np.ndarray) -> np.ndarray:
        return array.copy() if self.copy else array

    def _info(self) -> dict[str, Any]:
        return {
            "distance": np.asarray(self.sim.distances(), dtype=np.float32),
            "_distance": self._all,
            "fetches": np.asarray(self.sim.episode_fetches(), dtype=np.int64),
            "_fetches": self._all,
            "terrain": self._buf.terrain.astype(np.int64),
            "_terrain": self._all,
        }

    def reset(
        self,
        *,
        seed: Optional[Union[int, Sequence[int]]] = None,
        options: Optional[dict[str, Any]] = None,
    ):
        """Starts every episode afresh. A seed rebuilds the envs from it (the
        same seed gives the same episodes, curricula back at ``d_init``);
        without one the envs restart with new randomness and keep their
        curricula. One seed seeds all envs: a list is refused."""
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise TypeError(
                f"reset(seed=...) takes one int for all {self.num_envs} envs, not {type(seed).__name__}"
            )
        super().reset(seed=None if seed is None else int(seed))
        self.sim.reset(self._buf.obs, self._buf.terrain, None if seed is None else int(seed))
        return self._out(self._buf.obs), self._info()

    def step(self, actions):
        """Steps every env with ``actions`` (``[num_envs, action_dim]``)."""
        actions = np.ascontiguousarray(actions, dtype=np.float32)
        if actions.shape != self.action_space.shape:
            raise ValueError(
                f"actions of shape {actions.shape}, {self.action_space.shape} expected"
            )
        b = self._buf
        self.sim.step(actions, b.obs, b.reward, b.terminated, b.truncated, b.terrain, b.final_obs)
        terminated = b.terminated.view(bool)
        truncated = b.truncated.view(bool)
        info = self._info()
        ended = terminated | truncated
        if ended.any():
            final = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                final[i] = b.final_obs[i].copy()
            info["final_obs"] = final
            info["_final_obs"] = ended
            fetches = np.asarray(self.sim.last_episode_fetches(), dtype=np.int64)
            end = np.full(self.num_envs, None, dtype=object)
            names = self.sim.last_episode_ends()
            for i in np.flatnonzero(ended):
                end[i] = names[i]
            info["final_info"] = {
                "fetches": np.where(ended, fetches, 0),
                "_fetches": ended,
                "end": end,
                "_end": ended,
            }
            info["_final_info"] = ended
        return (
            self._out(b.obs),
            self._out(b.reward),
            self._out(terminated),
            self._out(truncated),
            info,
        )

    def close_extras(self, **kwargs):
        self.sim = None


class PupEnv(gym.Env):
    """One pup as a plain ``gymnasium.Env`` (for ``check_env`` and libraries
    that take single envs). It is a :class:`PupVectorEnv` of one env: an
    episode that ends returns its last observation, and the next
    ``reset()`` returns the first one of the episode Rust already began."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        config: ConfigLike = None,
        terrain: Optional[str] = None,
        seed: Optional[int] = None,
    ):
        self._vec = PupVectorEnv(
            config, num_envs=1, terrains=None if terrain is None else [terrain], seed=seed
        )
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space
        self._pending: Optional[tuple[np.ndarray, dict]] = None

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is None and self._pending is not None:
            obs, info = self._pending
            self._pending = None
            return obs, info
        self._pending = None
        obs, info = self._vec.reset(seed=seed)
        return obs[0], self._single(info)

    @staticmethod
    def _single(info: dict) -> dict:
        # `final_info` is a dict of per-env arrays itself.
        return {
            k: PupEnv._single(v) if isinstance(v, dict) else v[0]
            for k, v in info.items()
            if not k.startswith("_")
        }

    def step(self, action):
        obs, reward, terminated, truncated, info = self._vec.step(
            np.asarray(action, dtype=np.float32).reshape(1, -1)
        )
        single = self._single({k: v for k, v in info.items() if k != "final_obs"})
        if terminated[0] or truncated[0]:
            self._pending = (obs[0], single)
            return info["final_obs"][0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), single
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), single


def make_vec_env(
    config: ConfigLike = None,
    num_envs: Optional[int] = None,
    terrains: Optional[Sequence[str]] = None,
    seed: Optional[int] = None,
    threads: int = 1,
    copy: bool = True,
) -> PupVectorEnv:
    """The pup as a ``gymnasium.vector.VectorEnv``.

    ``config`` is a path to an env config or a job config (its ``[env]``), a
    TOML string of either, or ``None`` for the embedded default; ``num_envs``,
    ``terrains`` (``"kind:difficulty[:seed]"`` each) and ``seed`` override
    it. ``threads`` steps the envs on that many threads. A config pedigree
    refuses raises :class:`pedigree.PedigreeError` (a ``ValueError``) with
    pedigree's own message.
    """
    return PupVectorEnv(config, num_envs, terrains, seed, threads, copy)


def make_env(
    config: ConfigLike = None, terrain: Optional[str] = None, seed: Optional[int] = None
) -> PupEnv:
    """One pup as a ``gymnasium.Env`` (see :class:`PupEnv`)."""
    return PupEnv(config, terrain, seed)
