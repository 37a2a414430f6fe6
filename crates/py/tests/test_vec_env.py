"""The Gymnasium door: spaces, the checker, determinism against Rust, errors.

Run by ./launch/test (pytest crates/py/tests) against the wheel that
./launch/setup installs into .venv.
"""

from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

import pedigree

ROOT = Path(__file__).resolve().parents[3]
# Short episodes keep a test's rollouts to a second.
FAST = """
[task]
episode_s = 1.0
"""


def test_spaces_match_the_layout():
    env = pedigree.make_vec_env(num_envs=4, seed=1)
    assert isinstance(env, VectorEnv)
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    d = env.single_observation_space.shape[0]
    a = env.single_action_space.shape[0]
    assert d == sum(length for _, _, length, _ in env.layout)
    # Fields tile the observation in order, without gaps.
    offsets = [(off, length) for _, off, length, _ in env.layout]
    assert offsets[0][0] == 0
    for (o1, l1), (o2, _) in zip(offsets, offsets[1:]):
        assert o2 == o1 + l1
    assert a == len(env.joints) == 12
    assert env.observation_space == batch_space(env.single_observation_space, 4)
    assert env.action_space == batch_space(env.single_action_space, 4)
    assert env.single_observation_space.dtype == np.float32
    assert isinstance(env.layout_hash, int) and env.layout_hash > 0
    obs, info = env.reset(seed=3)
    assert obs.shape == (4, d) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert set(info) >= {"distance", "fetches", "terrain"}


def test_gymnasium_checker_passes_on_one_pup():
    env = pedigree.make_env(FAST, seed=2)
    check_env(env, skip_render_check=True)


def test_one_pup_ends_its_episode_and_hands_over_the_next():
    # 0.2 s: ten steps, standing still, to the time limit.
    env = pedigree.make_env("[task]\nepisode_s = 0.2\n", seed=4)
    env.reset(seed=4)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for t in range(10):
        obs, reward, terminated, truncated, info = env.step(zero)
        assert not terminated
        assert truncated == (t == 9)
    assert env.observation_space.contains(obs)
    assert info["final_info"]["end"] == "time_limit"
    assert info["final_info"]["fetches"] == 0
    # reset() gives the first observation of the episode Rust began, not
    # the last one of the episode that ended.
    first, _ = env.reset()
    assert not np.array_equal(first, obs)
    obs, _, terminated, truncated, info = env.step(zero)
    assert not (terminated or truncated) and "final_info" not in info


def test_a_seed_gives_what_the_rust_side_gives_bit_for_bit():
    n, steps = 3, 40
    terrains = ["flat:0.0", "rough:0.5"]
    env = pedigree.make_vec_env(FAST, num_envs=n, terrains=terrains, seed=11)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps, n, env.single_action_space.shape[0])).astype(np.float32)
    obs, _ = env.reset(seed=11)
    python = [obs.copy()]
    for t in range(steps):
        obs, *_ = env.step(actions[t])
        python.append(obs.copy())
    python = np.stack(python).reshape(steps + 1, -1)
    rust = pedigree.rust_rollout(actions, FAST, num_envs=n, terrains=terrains, seed=11)
    assert rust.shape == python.shape
    assert np.array_equal(rust.view(np.uint32), python.view(np.uint32)), "not bit for bit"
    # The same seed again, through Python again.
    obs2, _ = env.reset(seed=11)
    assert np.array_equal(obs2, python[0].reshape(n, -1))


def test_a_random_rollout_has_no_nan_and_ends_episodes_the_gymnasium_way():
    n = 8
    env = pedigree.make_vec_env(FAST, num_envs=n, terrains=["rough:0.5", "stairs_up:0.3"], seed=5)
    env.action_space.seed(5)
    obs, info = env.reset(seed=5)
    ended_any = False
    for _ in range(120):  # episodes of 1 s end within this
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.isfinite(obs).all() and np.isfinite(reward).all()
        assert terminated.dtype == bool and truncated.dtype == bool
        ended = terminated | truncated
        if ended.any():
            ended_any = True
            assert np.array_equal(info["_final_obs"], ended)
            for i in range(n):
                final = info["final_obs"][i]
                if ended[i]:
                    assert final.shape == obs[i].shape and np.isfinite(final).all()
                    # The last observation of an episode is not the first of the next.
                    assert not np.array_equal(final, obs[i])
                else:
                    assert final is None
        assert ((info["terrain"] >= 0) & (info["terrain"] < 2)).all()
        assert (info["distance"] > 0).all()
    assert ended_any, "no episode ended in 120 steps of 1 s episodes"


def test_an_ended_episode_says_why():
    # Standing still runs to the time limit; every joint driven to the end
    # of its range folds the legs, a termination well before it.
    n = 4
    for action, expect_truncated in [(0.0, True), (10.0, False)]:
        env = pedigree.make_vec_env(FAST, num_envs=n, terrains=["flat:0"], seed=3)
        env.reset(seed=3)
        ends = [None] * n
        for _ in range(60):
            _, _, terminated, truncated, info = env.step(np.full((n, 12), action, np.float32))
            ended = terminated | truncated
            if ended.any():
                assert np.array_equal(info["final_info"]["_end"], ended)
                for i in np.flatnonzero(ended):
                    if ends[i] is None:
                        ends[i] = (info["final_info"]["end"][i], bool(truncated[i]))
                for i in np.flatnonzero(~ended):
                    assert info["final_info"]["end"][i] is None
        for end, truncated_ in ends:
            assert truncated_ == expect_truncated
            if expect_truncated:
                assert end == "time_limit"
            else:
                assert end in {"fell", "off_map", "tilt", "base_contact", "knee", "non_finite"}


def test_copies_by_default_and_own_buffers_on_request():
    env = pedigree.make_vec_env(num_envs=2, seed=1)
    obs, _ = env.reset(seed=1)
    step_obs, *_ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert not np.shares_memory(obs, step_obs)
    fast = pedigree.make_vec_env(num_envs=2, seed=1, copy=False)
    a, _ = fast.reset(seed=1)
    b, *_ = fast.step(np.zeros(fast.action_space.shape, dtype=np.float32))
    assert np.shares_memory(a, b)


def test_errors_from_rust_arrive_with_rusts_message(tmp_path):
    with pytest.raises(pedigree.PedigreeError, match="num_envs"):
        pedigree.make_vec_env(num_envs=0)
    with pytest.raises(pedigree.PedigreeError, match="terrain `lava:0.5`"):
        pedigree.make_vec_env(terrains=["lava:0.5"])
    bad = tmp_path / "env.toml"
    bad.write_text("[task]\nepisode_s = -1.0\n")
    with pytest.raises(pedigree.PedigreeError, match="episode_s") as e:
        pedigree.make_vec_env(bad)
    assert str(bad) in str(e.value)
    missing = tmp_path / "robot.toml"
    missing.write_text('[robot]\nurdf = "nowhere.urdf"\n')
    with pytest.raises(pedigree.PedigreeError, match="nowhere.urdf"):
        pedigree.make_vec_env(missing)
    with pytest.raises(pedigree.PedigreeError, match="neither a file nor TOML"):
        pedigree.make_vec_env("no/such/file.toml")
    env = pedigree.make_vec_env(num_envs=2)
    with pytest.raises(ValueError, match=r"actions of shape \(3, 12\)"):
        env.step(np.zeros((3, 12), dtype=np.float32))
    with pytest.raises(TypeError, match="one int"):
        env.reset(seed=[1, 2])


def test_a_job_config_is_read_for_its_env():
    env = pedigree.make_vec_env(ROOT / "configs/jobs/specialist-rough.toml", num_envs=2)
    assert env.terrains[0].startswith("rough:0.5")
