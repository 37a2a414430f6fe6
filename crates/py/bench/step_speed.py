"""Env steps per second through Python against the Rust VecEnv alone, in one
run (issue: Python may cost at most 10% of Rust's steps/s at 64 envs).

    .venv/bin/python crates/py/bench/step_speed.py [--envs 64] [--steps 200] [--rounds 3]

Both step the same envs (rough:0.5, one thread) with the same actions
drawn up front; the two alternate for ``--rounds`` rounds so that a noisy
machine affects both alike, and the median of each is printed.
"""

import argparse
import statistics
import time

import numpy as np

import pedigree


def python_steps_per_second(actions, envs, terrains, seed, copy):
    env = pedigree.make_vec_env(num_envs=envs, terrains=terrains, seed=seed, copy=copy)
    env.reset(seed=seed)
    start = time.perf_counter()
    for step in actions:
        env.step(step)
    return len(actions) * envs / (time.perf_counter() - start)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--terrain", default="rough:0.5")
    a = p.parse_args()
    terrains = [a.terrain]
    probe = pedigree.make_vec_env(num_envs=a.envs, terrains=terrains, seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(a.steps, a.envs, probe.single_action_space.shape[0]))
    actions = actions.astype(np.float32)
    rust, python, python_nocopy = [], [], []
    for _ in range(a.rounds):
        rust.append(pedigree.rust_steps_per_second(actions, num_envs=a.envs, terrains=terrains, seed=0))
        python.append(python_steps_per_second(actions, a.envs, terrains, 0, copy=True))
        python_nocopy.append(python_steps_per_second(actions, a.envs, terrains, 0, copy=False))
    r, py, pn = (statistics.median(x) for x in (rust, python, python_nocopy))
    print(f"{a.envs} envs on {a.terrain}, {a.steps} steps, median of {a.rounds} rounds (env steps/s):")
    print(f"  Rust VecEnv alone:          {r:10,.0f}")
    print(f"  Python, copies (default):   {py:10,.0f}   {py / r:.3f}x Rust")
    print(f"  Python, own buffers:        {pn:10,.0f}   {pn / r:.3f}x Rust")


if __name__ == "__main__":
    main()
