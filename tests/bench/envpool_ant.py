"""Yardstick: EnvPool's Ant-v5 env steps/s with random actions on one
thread: 16 envs (the pup bench's batch) stepped synchronously as one batch
(num_envs = batch_size = 16, num_threads = 1). One env per call would
measure Python's call overhead instead (≈ 2,600 env steps/s here against
≈ 4,400 batched).

Prints one JSON object. Used by tests/bench/mujoco_ant.sh.
"""
import json
import sys
import time

import envpool
import numpy as np

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
envs = 16
env = envpool.make_gymnasium("Ant-v5", num_envs=envs, batch_size=envs, num_threads=1, seed=0)
env.reset()
rng = np.random.default_rng(0)
low, high = env.action_space.low, env.action_space.high
act = lambda: rng.uniform(low, high, size=(envs,) + low.shape).astype(np.float32)
for _ in range(200):  # warm-up (EnvPool resets finished envs itself)
    env.step(act())
steps = 0
start = time.perf_counter()
while time.perf_counter() - start < seconds:
    env.step(act())
    steps += envs
elapsed = time.perf_counter() - start
print(json.dumps({"env": "EnvPool Ant-v5", "envs": envs, "env_steps_per_s": steps / elapsed, "seconds": elapsed}))
