#!/usr/bin/env python3
"""Policy mean against sampled actions, over every trained species of a run.

    python3 tests/bench/mean_vs_sampled.py RUN_DIR [--json]

Reads each training job's final scoring (`workers/*/jobs/*/eval-*.json`,
written by `pedigree eval --actions both`, checkpoints along the way left
out) and its learner's `metrics.csv` (σ, the policy's mean std, at the last
iteration), and prints per (job, terrain): d* of the mean and of sampled
actions with their intervals, which one is shown higher, how the episodes of
each ended, and σ. The closing lines relate the gap to σ and to how the
mean's episodes end, the evidence for which actions a score should use
(docs/learning.md, "The policy mean against sampled actions").
"""

import csv
import glob
import json
import os
import sys

CAUSES = ["time_limit", "fell", "off_map", "tilt", "base_contact", "knee", "non_finite"]


def last_sigma(job_dir):
    for path in glob.glob(os.path.join(job_dir, "**", "metrics.csv"), recursive=True):
        if os.sep + "metrics" + os.sep in path:
            continue  # per-process metrics, not the learner's log
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        if rows:
            return float(rows[-1]["policy/mean_std"]), int(float(rows[-1]["iteration"]))
    return None, None


def job_name(job_dir):
    for path in glob.glob(os.path.join(job_dir, "*.toml")):
        name = os.path.basename(path)[: -len(".toml")]
        if not name.startswith("eval-env"):
            return name
    return os.path.basename(job_dir)


def rows_of(run_dir):
    out = []
    for path in sorted(glob.glob(os.path.join(run_dir, "workers", "*", "jobs", "*", "eval-*.json"))):
        if os.path.basename(path).startswith("eval-along-"):
            continue
        job_dir = os.path.dirname(path)
        with open(path) as f:
            report = json.load(f)
        sigma, iteration = last_sigma(job_dir)
        for t in report["terrains"]:
            mean, sampled = t.get("ladder_mean"), t.get("ladder_sampled")
            if not mean or not sampled:
                continue
            out.append(
                {
                    "job": job_name(job_dir),
                    "terrain": t["terrain"],
                    "sigma": sigma,
                    "iteration": iteration,
                    "mean": mean["score"],
                    "sampled": sampled["score"],
                    "mean_ends": mean.get("ends", {}),
                    "sampled_ends": sampled.get("ends", {}),
                    "mean_treats": mean["treats_per_episode"],
                    "sampled_treats": sampled["treats_per_episode"],
                }
            )
    return out


def shown(a, b):
    return a["lo"] > b["hi"]


def ends_text(ends):
    total = sum(ends.get(c, 0) for c in CAUSES) or 1
    parts = [f"{c} {ends.get(c, 0) / total:.0%}" for c in CAUSES if ends.get(c, 0)]
    return ", ".join(parts)


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if len(args) != 1:
        sys.exit(__doc__)
    rows = rows_of(args[0])
    if not rows:
        sys.exit(f"{args[0]}: no final scoring with both mean and sampled actions")
    if "--json" in sys.argv:
        print(json.dumps(rows, indent=1))
        return
    print("| job | terrain | σ | mean d* [95%] | sampled d* [95%] | shown higher | mean ends | sampled ends |")
    print("|---|---|---|---|---|---|---|---|")
    tally = {"mean": 0, "sampled": 0, "neither": 0}
    for r in rows:
        m, s = r["mean"], r["sampled"]
        who = "mean" if shown(m, s) else "sampled" if shown(s, m) else "neither"
        tally[who] += 1
        sigma = f"{r['sigma']:.3f}" if r["sigma"] is not None else "–"
        print(
            f"| {r['job']} | {r['terrain']} | {sigma} | {m['d_star']:.2f} [{m['lo']:.2f}, {m['hi']:.2f}] "
            f"| {s['d_star']:.2f} [{s['lo']:.2f}, {s['hi']:.2f}] | {who} "
            f"| {ends_text(r['mean_ends'])} | {ends_text(r['sampled_ends'])} |"
        )
    n = len(rows)
    print(f"\n{n} scores: the mean shown higher in {tally['mean']}, sampled actions in {tally['sampled']}, neither in {tally['neither']}.")
    gaps = [(r["sigma"], r["mean"]["d_star"] - r["sampled"]["d_star"]) for r in rows if r["sigma"] is not None]
    if len(gaps) > 2:
        xs, ys = [g[0] for g in gaps], [g[1] for g in gaps]
        mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
        sxy = sum((x - mx) * (y - my) for x, y in gaps)
        sxx = sum((x - mx) ** 2 for x in xs)
        syy = sum((y - my) ** 2 for y in ys)
        r = sxy / (sxx * syy) ** 0.5 if sxx > 0 and syy > 0 else float("nan")
        print(f"mean − sampled d*: {my:+.2f} m on average; correlation with σ at the end of training: r = {r:+.2f} over {len(gaps)} scores (σ from {min(xs):.3f} to {max(xs):.3f}).")

    def share(which, cause):
        tot = sum(sum(r[which].get(c, 0) for c in CAUSES) for r in rows) or 1
        return sum(r[which].get(cause, 0) for r in rows) / tot

    print(
        "episodes ending on base contact: mean {:.0%}, sampled {:.0%}; at the time limit: mean {:.0%}, sampled {:.0%}.".format(
            share("mean_ends", "base_contact"),
            share("sampled_ends", "base_contact"),
            share("mean_ends", "time_limit"),
            share("sampled_ends", "time_limit"),
        )
    )


if __name__ == "__main__":
    main()
