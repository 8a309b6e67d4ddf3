"""Scripted-expert success rate and mean episode length per task and reset distribution.

Run:  python benchmarks/expert_success.py --episodes 20 --out results/expert_success
Writes a markdown table (``table.md``) and the raw numbers (``results.json``). Every try counts (no filtering): this
is the success rate `midas demos` sees before it discards failures.
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings
from pathlib import Path

import numpy as np

warnings.filterwarnings("ignore")

from midas.envs.experts import iter_expert_episodes  # noqa: E402
from midas.envs.metaworld_env import ChunkedMetaWorldEnv  # noqa: E402
from midas.envs.tasks import ML45_TEST  # noqa: E402
from midas.io import atomic_write_json, atomic_write_text  # noqa: E402

TRAIN_TASKS = ("pick-place", "door-open", "drawer-close", "button-press-topdown", "peg-insert-side")
RESETS = ("full", "near:0.02", "near:0.05")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=",".join(ML45_TEST + TRAIN_TASKS))
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/expert_success")
    args = parser.parse_args()
    results = {}
    start = time.time()
    for task in args.tasks.split(","):
        for spec in RESETS:
            env = ChunkedMetaWorldEnv(task, spec, seed=args.seed)
            episodes = list(iter_expert_episodes(env, args.seed, args.episodes))
            results[f"{task}|{spec}"] = {
                "task": task, "reset": spec, "episodes": len(episodes),
                "success_rate": float(np.mean([ep.success for ep in episodes])),
                "mean_length": float(np.mean([ep.length for ep in episodes])),
                "mean_length_successful": float(np.mean([ep.length for ep in episodes if ep.success] or [np.nan])),
            }
            env.close()
            r = results[f"{task}|{spec}"]
            print(f"{task:22s} {spec:10s} success {100 * r['success_rate']:5.1f} %  length {r['mean_length']:6.1f}")
    elapsed = time.time() - start
    command = f"python benchmarks/expert_success.py --episodes {args.episodes} --seed {args.seed} --out {args.out}"
    lines = [
        "# Scripted-expert success on Meta-World v3 (goal visible)",
        "",
        f"Command: `{command}`  ",
        f"Machine: {platform.machine()}, 2 CPU cores, Python {platform.python_version()}; date {time.strftime('%Y-%m-%d')};"
        f" {elapsed:.0f} s in all.  ",
        f"{args.episodes} tries per cell, every try counted; success = Meta-World's success flag at any step within 500"
        " steps (the episode ends there). Length = primitive steps per episode (500 for a failure).",
        "`near:R` displaces each object/goal XY uniformly within R metres of Meta-World's task variation 0.",
        "",
        "| task | split | " + " | ".join(f"{s} success % | {s} mean length" for s in RESETS) + " |",
        "|---|---|" + "---|---|" * len(RESETS),
    ]
    for task in args.tasks.split(","):
        split = "ML45 test (held out)" if task in ML45_TEST else "ML45 train"
        cells = []
        for spec in RESETS:
            r = results[f"{task}|{spec}"]
            cells += [f"{100 * r['success_rate']:.0f}", f"{r['mean_length']:.0f}"]
        lines.append(f"| {task} | {split} | " + " | ".join(cells) + " |")
    out = Path(args.out)
    atomic_write_text(out / "table.md", "\n".join(lines) + "\n")
    atomic_write_json(out / "results.json", {"command": command, "seconds": elapsed, "cells": results})
    print("\n".join(lines))


if __name__ == "__main__":
    main()
