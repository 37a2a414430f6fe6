"""Stable-Baselines3 trains on pedigree's env through `pedigree.sb3`: two
short PPO rollouts on a tiny network, and the adapter's episode ends carry
what SB3 bootstraps from."""

import numpy as np
import pytest

import pedigree

sb3 = pytest.importorskip("stable_baselines3")

FAST = """
[task]
episode_s = 0.5
"""


def test_sb3_ppo_runs_on_the_adapter_and_sees_episode_ends():
    from stable_baselines3.common.vec_env import VecMonitor

    from pedigree.sb3 import Sb3VecEnv

    env = Sb3VecEnv(pedigree.make_vec_env(FAST, num_envs=4, seed=1))
    obs = env.reset()
    assert obs.shape == (4, env.observation_space.shape[0])
    ended = 0
    for _ in range(40):
        obs, reward, dones, infos = env.step(np.zeros((4, 12), dtype=np.float32))
        for done, info in zip(dones, infos):
            if done:
                ended += 1
                assert info["terminal_observation"].shape == obs[0].shape
                assert "TimeLimit.truncated" in info
    assert ended > 0
    model = sb3.PPO(
        "MlpPolicy",
        VecMonitor(env),
        n_steps=16,
        batch_size=32,
        n_epochs=1,
        policy_kwargs={"net_arch": [8]},
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=2 * 16 * 4)
    assert model.num_timesteps == 2 * 16 * 4
    assert len(model.ep_info_buffer) > 0, "VecMonitor saw no episode end"
