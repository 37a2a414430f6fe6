"""Yardstick: gymnasium Ant-v5 env steps/s with random actions, one process.

Prints one JSON object. Used by tests/bench/mujoco_ant.sh.
"""
import json
import sys
import time

import gymnasium as gym

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
env = gym.make("Ant-v5")
env.reset(seed=0)
env.action_space.seed(0)
for _ in range(200):  # warm-up
    _, _, term, trunc, _ = env.step(env.action_space.sample())
    if term or trunc:
        env.reset()
steps = 0
start = time.perf_counter()
while time.perf_counter() - start < seconds:
    _, _, term, trunc, _ = env.step(env.action_space.sample())
    steps += 1
    if term or trunc:
        env.reset()
elapsed = time.perf_counter() - start
print(json.dumps({"env": "Ant-v5", "env_steps_per_s": steps / elapsed, "seconds": elapsed}))
