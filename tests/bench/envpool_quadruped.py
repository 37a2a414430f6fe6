"""Yardstick: EnvPool's dm_control quadruped (`QuadrupedWalk-v1`: C++
MuJoCo, 12 actuators, 4 physics steps per control step, as the pup) with
random actions, 16 envs stepped synchronously as one batch on one thread
(num_envs = batch_size = 16, num_threads = 1), like `pedigree bench sim
--envs 16`.

Prints one JSON object. Used by tests/bench/quadruped.sh.
    python envpool_quadruped.py [SECONDS=10] [TASK=QuadrupedWalk-v1]
"""
import json
import sys
import time

import envpool
import numpy as np

seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
task = sys.argv[2] if len(sys.argv) > 2 else "QuadrupedWalk-v1"
envs = 16
env = envpool.make_dm(task, num_envs=envs, batch_size=envs, num_threads=1, seed=0)
env.reset()
spec = env.action_spec()
low, high = spec.minimum, spec.maximum
rng = np.random.default_rng(0)
act = lambda: rng.uniform(low, high, size=(envs,) + spec.shape).astype(np.float64)
for _ in range(100):  # warm-up (EnvPool resets finished envs itself)
    env.step(act())
steps = 0
start = time.perf_counter()
while time.perf_counter() - start < seconds:
    env.step(act())
    steps += envs
elapsed = time.perf_counter() - start
print(json.dumps({"env": f"EnvPool {task}", "envs": envs, "env_steps_per_s": steps / elapsed,
                  "seconds": elapsed, "actuators": int(np.prod(spec.shape))}))
