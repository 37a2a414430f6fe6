"""Trains the pup with Stable-Baselines3's PPO on pedigree's vector env.

    .venv/bin/python crates/py/examples/sb3_ppo.py [--minutes 8] [--envs 32] [--terrain flat:0.0] [--out runs/sb3-flat]

launch/setup installs stable-baselines3 into .venv. Stable-Baselines3
because it is the PyTorch RL library most people already know, and its PPO
is the algorithm pedigree's learner runs, so the two curves are comparable. It writes ``curve.csv`` (minutes, env steps, the
training curriculum's median treat distance d and mean episode return) and,
when matplotlib is installed, ``curve.png`` into ``--out``, and saves the
SB3 model there.
"""

import argparse
import csv
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor

import pedigree
from pedigree.sb3 import Sb3VecEnv


class Curve(BaseCallback):
    """Records the curve after each rollout and stops at the time budget."""

    def __init__(self, pup: pedigree.PupVectorEnv, minutes: float):
        super().__init__()
        self.pup, self.budget_s = pup, minutes * 60
        self.rows: list[tuple[float, int, float, float]] = []
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        return time.perf_counter() - self.start < self.budget_s

    def _on_rollout_end(self) -> None:
        minutes = (time.perf_counter() - self.start) / 60
        d = float(np.median(self.pup.sim.distances()))
        returns = [e["r"] for e in self.model.ep_info_buffer]
        ret = float(np.mean(returns)) if returns else float("nan")
        self.rows.append((minutes, self.num_timesteps, d, ret))
        print(f"{minutes:6.2f} min  {self.num_timesteps:9d} steps  median d {d:5.2f} m  return {ret:7.2f}", flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=8.0)
    p.add_argument("--envs", type=int, default=32)
    p.add_argument("--terrain", default="flat:0.0")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=Path("runs/sb3-flat"))
    a = p.parse_args()
    torch.set_num_threads(1)
    a.out.mkdir(parents=True, exist_ok=True)
    pup = pedigree.make_vec_env(num_envs=a.envs, terrains=[a.terrain], seed=a.seed)
    env = VecMonitor(Sb3VecEnv(pup))
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=48,
        batch_size=a.envs * 48 // 4,
        n_epochs=5,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        target_kl=0.05,
        policy_kwargs={
            "net_arch": [256, 128, 64],
            "activation_fn": torch.nn.ELU,
            "log_std_init": float(np.log(0.5)),
        },
        seed=a.seed,
        device="cpu",
        verbose=0,
    )
    curve = Curve(pup, a.minutes)
    model.learn(total_timesteps=10**12, callback=curve)
    model.save(a.out / "model")
    with open(a.out / "curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["minutes", "env_steps", "median_distance_m", "mean_episode_return"])
        w.writerows(curve.rows)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(f"wrote {a.out / 'curve.csv'} (install matplotlib for curve.png)")
        return
    t, _, d, _ = zip(*curve.rows)
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(t, d)
    ax.set_xlabel("minutes (1 core for torch)")
    ax.set_ylabel("training curriculum median d (m)")
    ax.set_title(f"SB3 PPO on pedigree's {a.terrain}, {a.envs} envs")
    fig.tight_layout()
    fig.savefig(a.out / "curve.png", dpi=110)
    print(f"wrote {a.out / 'curve.csv'} and {a.out / 'curve.png'}")


if __name__ == "__main__":
    main()
