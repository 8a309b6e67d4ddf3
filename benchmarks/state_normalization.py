"""How a generalist's state normalisation treats a task's demonstrations, and what that does to its view of objects.

For each state token: the largest and the mean |z| of the demonstrations' frames under the policy's normalisation
(z = (state - mean) / std, the std floored at 1e-2 when the generalist was pretrained). For each object slot: how far
the head's context moves when that object alone moves by --shift metres along x or y, relative to the context's norm
(averaged over the frames); a policy can only act on an object's position as far as its context moves with it. Both
are reported with the normalisation as loaded and, with --recenter-sd SD, after Stage I's re-centring
(``stage1.state_recenter_sd=SD``). No simulator; seconds on a CPU.

Run:  python benchmarks/state_normalization.py --demos DIR [--policy FOLDER] [--recenter-sd 3 [--recenter-std 0.1]]
      [--shift 0.05] [--json F] [--table F]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from midas.data.episodes import read_episodes
from midas.envs.registry import tasks_family
from midas.errors import MidasError
from midas.io import atomic_write_json, atomic_write_text
from midas.policies.folders import default_generalist, folder_reference
from midas.policies.loading import load_policy
from midas.provenance import capture, finish


def object_slots(policy) -> list[tuple[str, int]]:
    """(token name, index of its x value) of each object token: its first three values are a position."""
    return [(name, lo) for name, lo, _ in policy.config.state_tokens
            if name.startswith("object") and not name.endswith("_prev")]


@torch.no_grad()
def head_context(policy, states: torch.Tensor, instructions: list[str]) -> torch.Tensor:
    return policy.head_context(policy.tokens({"state": states, "instruction": instructions}))


def context_shift(policy, states: torch.Tensor, instructions: list[str], reference: torch.Tensor, index: int,
                  shift: float) -> float:
    """Mean over the frames of ||c(s + shift e_index) - c(s)|| / ||c(s)||, c the head's context (``reference`` is
    c(s), computed once per report)."""
    moved = states.clone()
    moved[:, index] += shift
    change = head_context(policy, moved, instructions) - reference
    return float((change.norm(dim=1) / reference.norm(dim=1)).mean())


def report(policy, states: torch.Tensor, instructions: list[str], shift: float) -> dict:
    """The normalised values per token and the context's shift per object slot, under ``policy``'s normalisation."""
    z = ((states - policy.state_mean) / policy.state_std).abs()
    tokens = {name: {"max_abs_z": round(float(z[:, lo:hi].max()), 2), "mean_abs_z": round(float(z[:, lo:hi].mean()), 2)}
              for name, lo, hi in policy.config.state_tokens}
    reference = head_context(policy, states, instructions)
    slots = {name: {axis: round(context_shift(policy, states, instructions, reference, x + k, shift), 4)
                    for k, axis in enumerate("xy")} for name, x in object_slots(policy)}
    return {"tokens": tokens, "context_shift": slots}


def table(results: dict[str, dict], shift: float) -> str:
    names = list(next(iter(results.values()))["tokens"])
    heads = list(results)
    lines = ["| token | " + " | ".join(f"max / mean abs z, {h}" for h in heads) + " | "
             + " | ".join(f"context shift for {shift * 100:g} cm in x / y, {h}" for h in heads) + " |",
             "|---" * (1 + 2 * len(heads)) + "|"]
    for name in names:
        zs = [f"{r['tokens'][name]['max_abs_z']:.1f} / {r['tokens'][name]['mean_abs_z']:.2f}" for r in results.values()]
        shifts = [f"{r['context_shift'][name]['x']:.4f} / {r['context_shift'][name]['y']:.4f}"
                  if name in r["context_shift"] else "" for r in results.values()]
        lines.append(f"| {name} | " + " | ".join(zs) + " | " + " | ".join(shifts) + " |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", required=True, help="a midas dataset folder (the task's demonstrations)")
    parser.add_argument("--policy", help="a generalist or Stage I policy folder (default: the shipped generalist of"
                                         " the demonstrations' family)")
    parser.add_argument("--recenter-sd", type=float, default=0.0,
                        help="also report after stage1.state_recenter_sd=SD's re-centring (0: only as loaded)")
    parser.add_argument("--recenter-std", type=float, default=0.0,
                        help="with --recenter-sd, stage1.state_recenter_std: the moved values' std floor (0: kept)")
    parser.add_argument("--shift", type=float, default=0.05, help="how far each object is moved, in metres")
    parser.add_argument("--json", help="write the report and the provenance here")
    parser.add_argument("--table", help="write the markdown table here")
    return parser.parse_args(argv)


def measure(args: argparse.Namespace) -> tuple[str, dict]:
    """The markdown table and the JSON record of the report ``args`` ask for."""
    provenance = capture() | {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])}
    episodes = read_episodes(args.demos)
    folder = Path(args.policy or default_generalist(tasks_family(sorted({ep.task for ep in episodes})).name))
    policy = load_policy(folder)
    if not hasattr(policy, "recenter_state_normalization"):
        raise MidasError(f"{str(folder)!r} is not a generalist or Stage I policy: expected one with a state"
                         " normalisation.")
    states = torch.from_numpy(np.concatenate([ep.states for ep in episodes]))
    instructions = [ep.instruction for ep in episodes for _ in range(len(ep.states))]
    results = {"as loaded": report(policy, states, instructions, args.shift)}
    recentered: list[int] = []
    if args.recenter_sd > 0:
        recentered = policy.recenter_state_normalization(states, args.recenter_sd, args.recenter_std)
        floor = f", std >= {args.recenter_std:g}" if args.recenter_std > 0 else ""
        results[f"re-centred at {args.recenter_sd:g} sd{floor}"] = report(policy, states, instructions, args.shift)
    record = {"policy": folder_reference(folder) or str(folder), "frames": len(states), "shift_m": args.shift,
              "recentered_state_values": recentered, "results": results, "provenance": finish(provenance)}
    return table(results, args.shift), record


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    try:
        text, record = measure(args)
    except MidasError as error:
        raise SystemExit(f"state_normalization: {error}") from None
    print(text + (f"re-centred state values: {record['recentered_state_values']}\n" if args.recenter_sd > 0 else ""))
    for path, write, content in ((args.json, atomic_write_json, record), (args.table, atomic_write_text, text)):
        if path:
            write(Path(path), content)


if __name__ == "__main__":
    main()
