"""pedigree's vector env for Stable-Baselines3, whose ``VecEnv`` API is
older than Gymnasium's vector API: ``Sb3VecEnv(make_vec_env(...))``.

Needs ``stable-baselines3`` (not a dependency of the package). Wrap it in
SB3's ``VecMonitor`` for episode returns in SB3's logs.
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from ._vector import PupVectorEnv


class Sb3VecEnv(VecEnv):
    """A :class:`pedigree.PupVectorEnv` behind SB3's ``VecEnv`` API: ``dones``
    is terminated or truncated, and each ended env's info carries
    ``terminal_observation`` and ``TimeLimit.truncated``, as SB3 expects (the
    pup resets in the same step, as SB3's own vector envs do)."""

    def __init__(self, env: PupVectorEnv):
        self.env = env
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: Optional[np.ndarray] = None

    def reset(self):
        seed = self._seeds[0]
        obs, _ = self.env.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [
            {"distance": float(info["distance"][i]), "terrain": int(info["terrain"][i])}
            for i in range(self.num_envs)
        ]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["fetches"] = int(info["final_info"]["fetches"][i])
        return obs, reward, dones, infos

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.env, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        method = getattr(self.env, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
