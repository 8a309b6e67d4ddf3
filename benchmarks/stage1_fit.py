"""Stage I diagnosis: how closely does a policy reproduce its demonstrations' chunks, open loop?

For every chunk window of the demonstrations (one per primitive step, as Stage I trains on them), the policy samples
a chunk from the demonstrated state (flow noise seeded) and the mean |sampled - demonstrated| is reported per action
dimension, over all values and over each chunk's first action. A policy that fails in closed loop while its open-loop
error is small suffers from compounding error; one whose error is large is under-fitted (more Stage I steps).

Run:  python benchmarks/stage1_fit.py --demos runs/bench/libero-10-2/s0/demos --policy runs/bench/libero-10-2/s0/stage1
          [--policy OTHER ...] [--base] [--phases 5] [--json fit.json]

``--phases N`` also splits each demonstration's windows into N equal parts by time and reports the error per part
(averaged over demonstrations), to see whether the fit is worse in some phase of the task.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from midas.config import EnvConfig
from midas.data.episodes import read_episodes
from midas.data.replay import episode_to_chunks
from midas.envs.registry import find_task
from midas.errors import MidasError
from midas.io import atomic_write_json
from midas.policies.folders import default_generalist
from midas.policies.loading import load_policy
from midas.provenance import capture_script, finish


def open_loop_error(policy, states: torch.Tensor, chunks: torch.Tensor, instruction: str, seed: int,
                    batch: int = 64) -> torch.Tensor:
    """|sampled - demonstrated| [N, C, A] of ``policy``'s chunks at ``states`` [N, S]."""
    generator = torch.Generator().manual_seed(seed)
    errors = []
    with torch.no_grad():
        for lo in range(0, len(states), batch):
            rows = states[lo:lo + batch]
            noise = torch.randn((len(rows), *policy.noise_shape), generator=generator)
            sampled = policy.sample({"state": rows, "instruction": [instruction] * len(rows)}, noise)
            errors.append((sampled - chunks[lo:lo + batch]).abs())
    return torch.cat(errors)


def phase_errors(error: torch.Tensor, lengths: list[int], phases: int) -> list[dict]:
    """Per time part: the per-dimension error averaged within each demonstration (its ``lengths[i]`` consecutive
    windows of ``error`` cut into ``phases`` equal parts by time), then over demonstrations."""
    per_demo = []  # [demos, phases, A]
    for demo in torch.split(error, lengths):
        part = torch.as_tensor(np.arange(len(demo)) * phases // len(demo))
        per_demo.append(torch.stack([demo[part == k].mean(dim=(0, 1)) for k in range(phases)]))
    mean = torch.stack(per_demo).nanmean(dim=0)  # a demo shorter than ``phases`` leaves some parts empty
    return [{"per_dim": row.tolist(), "all": row.mean().item()} for row in mean]


def main() -> None:
    try:
        measure()
    except MidasError as error:  # a bad folder or task: its one sentence, no traceback
        raise SystemExit(f"stage1_fit: {error}") from None


def measure() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", required=True, help="a dataset folder (midas demos) of one task")
    parser.add_argument("--policy", action="append", default=[], help="a policy or run folder (repeatable)")
    parser.add_argument("--base", action="store_true", help="also the generalist midas ships for the task's family")
    parser.add_argument("--seed", type=int, default=0, help="seed of the flow noise")
    parser.add_argument("--phases", type=int, default=0, help="also report the error in N equal time parts of each"
                        " demonstration (0: off)")
    parser.add_argument("--json", help="write the numbers here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    provenance = capture_script()  # commit, dirty flag, machine and load, as midas commands record them
    episodes = read_episodes(args.demos)
    tasks = sorted({e.task for e in episodes})
    if len(tasks) != 1:
        raise SystemExit(f"{args.demos}: holds demonstrations of {tasks}: expected one task.")
    family, _ = find_task(tasks[0])
    env_config = EnvConfig(family=family.name)
    if args.phases < 0:
        raise SystemExit(f"--phases is {args.phases}: expected 0 (off) or a positive number of parts.")
    windows = [episode_to_chunks(e, env_config, stride=1) for e in episodes]
    states = torch.as_tensor(np.concatenate([w["state"] for w in windows]))
    chunks = torch.as_tensor(np.concatenate([w["chunk"] for w in windows]))
    policies = {folder: folder for folder in args.policy}  # label -> folder
    if args.base:
        policies[f"shipped generalist ({family.name})"] = str(default_generalist(family.name))
    if not policies:
        raise SystemExit("Nothing to measure: expected --policy FOLDER (repeatable) or --base.")
    report = {"demos": args.demos, "task": tasks[0], "episodes": len(episodes), "windows": len(states),
              "demo_action_std": chunks.std(dim=(0, 1)).tolist(), "seed": args.seed, "policies": {}}
    print(f"{tasks[0]}: {len(episodes)} demonstration(s), {len(states)} chunk windows")
    print("| policy | mean abs error per action dim | all values | first action |")
    print("|---|---|---|---|")
    for label, folder in policies.items():
        error = open_loop_error(load_policy(folder), states, chunks, episodes[0].instruction, args.seed)
        fit = {"per_dim": error.mean(dim=(0, 1)).tolist(), "all": error.mean().item(),
               "first": error[:, 0].mean().item()}
        if args.phases:
            fit["phases"] = phase_errors(error, [len(w["state"]) for w in windows], args.phases)
        report["policies"][label] = fit
        print(f"| {label} | {', '.join(f'{v:.3f}' for v in fit['per_dim'])} | {fit['all']:.4f} | {fit['first']:.4f} |")
    for label, fit in report["policies"].items():
        if args.phases:
            print(f"\n{label}, by time part of the demonstrations (mean over them):")
            print("| part | mean abs error per action dim | all values |\n|---|---|---|")
            for k, part in enumerate(fit["phases"]):
                per_dim = ", ".join(f"{v:.3f}" for v in part["per_dim"])
                print(f"| {k + 1} of {args.phases} | {per_dim} | {part['all']:.4f} |")
    if args.json:
        atomic_write_json(Path(args.json), report | {"provenance": finish(provenance)})


if __name__ == "__main__":
    main()
