#!/usr/bin/env python3
"""The yardstick for `pedigree bench learn`: the same actor-critic, the same
PPO + BC update (forward, backward, gradient clip, Adam) on the same
minibatches, and the same no-grad inference at batch 64, in PyTorch-Python
with the same thread count. Runs both in the same session, alternating, and
prints the figures and the ratios (goal: pedigree / PyTorch >= 1.0).

Usage: source launch/env; python tests/bench/torch_mlp.py [--threads 1] [--rounds 2]
"""
import argparse
import json
import math
import os
import subprocess
import time

import torch
from torch import nn


def mlp(inp, hidden, out):
    layers, w = [], inp
    for h in hidden:
        layers += [nn.Linear(w, h), nn.ELU()]
        w = h
    layers.append(nn.Linear(w, out))
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    def __init__(self, d, a, hidden):
        super().__init__()
        self.actor = mlp(d, hidden, a)
        self.critic = mlp(d, hidden, 1)
        self.std = nn.Parameter(torch.ones(a))
        self.register_buffer("mean", torch.zeros(d))
        self.register_buffer("var", torch.ones(d))

    def normalize(self, x):
        return ((x - self.mean) / (self.var.sqrt() + 1e-2)).clamp(-5, 5)

    def dist(self, x):
        mu = self.actor(x)
        return mu, self.std.clamp_min(1e-3).expand_as(mu)


LN2PI = math.log(2 * math.pi)


def update(model, opt, data, epochs, minibatches, w, cfg):
    n = data["obs"].shape[0]
    mb = n // minibatches
    adv = data["adv"]
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    lr = 1e-3
    for _ in range(epochs):
        perm = torch.randperm(n)
        for k in range(minibatches):
            idx = perm[k * mb:(k + 1) * mb]
            obs = data["obs"][idx]
            act = data["act"][idx]
            mu, sd = model.dist(obs)
            v = model.critic(obs).squeeze(-1)
            lp = (-0.5 * ((act - mu) / sd) ** 2 - sd.log() - 0.5 * LN2PI).sum(-1)
            ent = (sd.log() + 0.5 + 0.5 * LN2PI).sum(-1).mean()
            omu, osd = data["mu"][idx], data["sigma"][idx]
            kl = ((sd / osd).log() + (osd ** 2 + (omu - mu) ** 2) / (2 * sd ** 2) - 0.5).sum(-1).mean()
            kl_v = kl.item()
            if kl_v > 0.02:
                lr = max(lr / 1.5, 1e-5)
            elif 0 < kl_v < 0.005:
                lr = min(lr * 1.5, 1e-2)
            for g in opt.param_groups:
                g["lr"] = lr
            ratio = (lp - data["lp"][idx]).exp()
            a = adv[idx]
            surr = torch.max(-a * ratio, -a * ratio.clamp(0.8, 1.2)).mean()
            ov, ret = data["v"][idx], data["ret"][idx]
            vc = ov + (v - ov).clamp(-0.2, 0.2)
            vl = torch.max((v - ret) ** 2, (vc - ret) ** 2).mean()
            m = data["mask"][idx]
            lab = m.sum().clamp_min(1)
            bc_mu = (((mu - data["emu"][idx]) ** 2).sum(-1) * m).sum() / lab
            bc_sd = (((sd - data["esd"][idx]) ** 2).sum(-1) * m).sum() / lab
            rl = surr + vl - cfg["entropy"] * ent
            loss = w * (bc_mu + bc_sd) + (1 - w) * rl
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            # pedigree reads every logged term back as a number, as here.
            for t in (bc_mu, bc_sd, surr, vl, ent):
                t.item()


def torch_bench(args):
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    d, a, n = args.obs, args.actions, args.envs * args.steps
    model = ActorCritic(d, a, args.hidden)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    u = lambda lo, hi, *s: torch.rand(*s) * (hi - lo) + lo
    data = {
        "obs": u(-1, 1, n, d), "act": u(-1, 1, n, a), "lp": u(-20, -10, n),
        "mu": u(-0.1, 0.1, n, a), "sigma": u(0.9, 1.1, n, a), "v": u(-1, 1, n),
        "ret": u(-1, 1, n), "adv": u(-1, 1, n), "emu": u(-0.1, 0.1, n, a),
        "esd": u(0.4, 0.6, n, a), "mask": torch.ones(n),
    }
    cfg = {"entropy": 0.005}
    update(model, opt, data, args.epochs, args.minibatches, 0.5, cfg)
    t0, updates = time.perf_counter(), 0
    while time.perf_counter() - t0 < args.seconds or updates < 2:
        update(model, opt, data, args.epochs, args.minibatches, 0.5, cfg)
        updates += 1
    dt = time.perf_counter() - t0
    sps = updates * args.epochs * n / dt
    obs = torch.randn(args.batch, d)

    def infer():
        with torch.no_grad():
            x = model.normalize(obs)
            mu, _ = model.dist(x)
            v = model.critic(x)
            return mu[0, 0].item(), v[0, 0].item()

    for _ in range(50):
        infer()
    t0, calls = time.perf_counter(), 0
    while time.perf_counter() - t0 < min(args.seconds, 3.0) or calls < 10:
        infer()
        calls += 1
    us = (time.perf_counter() - t0) * 1e6 / calls
    return {"update_samples_per_s": sps, "inference_us": us}


def pedigree_bench(args):
    binary = os.environ.get("PEDIGREE_BIN", "target/release/pedigree")
    cmd = [binary, "bench", "learn", "--json", "--threads", str(args.threads),
           "--obs", str(args.obs), "--actions", str(args.actions),
           "--hidden", ",".join(map(str, args.hidden)), "--envs", str(args.envs),
           "--steps", str(args.steps), "--minibatches", str(args.minibatches),
           "--epochs", str(args.epochs), "--seconds", str(args.seconds),
           "--batch", str(args.batch)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--obs", type=int, default=169)
    p.add_argument("--actions", type=int, default=12)
    p.add_argument("--hidden", type=lambda s: [int(x) for x in s.split(",")], default=[256, 128, 64])
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=24)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    best_p, best_t = None, None
    for r in range(args.rounds):
        pr = pedigree_bench(args)
        tr = torch_bench(args)
        print(f"round {r + 1}: pedigree {pr['update_samples_per_s']:.0f} samples/s, "
              f"{pr['inference_us']:.1f} us | PyTorch {tr['update_samples_per_s']:.0f} samples/s, "
              f"{tr['inference_us']:.1f} us", flush=True)
        if best_p is None or pr["update_samples_per_s"] > best_p["update_samples_per_s"]:
            best_p = pr
        if best_t is None or tr["update_samples_per_s"] > best_t["update_samples_per_s"]:
            best_t = tr
    upd = best_p["update_samples_per_s"] / best_t["update_samples_per_s"]
    inf = best_t["inference_us"] / best_p["inference_us"]
    mb = args.envs * args.steps // args.minibatches
    print(f"torch {torch.__version__}, {args.threads} thread(s), {args.obs}->{args.hidden}->{args.actions}, minibatch {mb}")
    print(f"update     pedigree {best_p['update_samples_per_s']:>9.0f}  PyTorch {best_t['update_samples_per_s']:>9.0f} samples/s  ratio {upd:.2f}")
    print(f"inference  pedigree {best_p['inference_us']:>9.1f}  PyTorch {best_t['inference_us']:>9.1f} us/batch {args.batch}  ratio {inf:.2f}")
    if args.json:
        print(json.dumps({"pedigree": best_p, "pytorch": best_t, "update_ratio": upd, "inference_ratio": inf}))


if __name__ == "__main__":
    main()
