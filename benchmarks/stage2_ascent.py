"""Stage II diagnosis: what PA-RL's ascent does to the critics' Q at several step rules, on a run's checkpoint.

From a ``midas rl`` run folder (its latest checkpoint, copied first so the run is untouched): one replay batch as the
updates draw it (success-balanced), the candidates PA-RL would rank (N actor samples and the clipped base chunk), and
for each ascent rule and step size: the mean Q gain of the M elites, the best refined elite's Q over the base chunk's
(mean, median, max and on the batch rows from B_succ), and how far it sits from the base chunk per action value. Also
the size of grad_a Q at the base chunks, the number that decides whether the paper's step of 1e-3 moves anything.

Run:  python benchmarks/stage2_ascent.py --run runs/bench/ml45/box-close/s2/midas [--steps 10]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import torch

from midas.algos.online import Stage2Run
from midas.config import apply_overrides, get_preset
from midas.envs.resets import parse_reset
from midas.policies.loading import load_policy
from midas.rl.losses import best_refined, refine_elites

RULES = (("gradient", 1e-3), ("gradient", 1e-2), ("gradient", 1e-1), ("gradient", 1.0),
         ("normalized", 1e-2), ("normalized", 3e-2), ("normalized", 1e-1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="a midas rl run folder with a checkpoint (state/)")
    parser.add_argument("--steps", type=int, default=10, help="ascent steps (cpu preset 10, paper 30)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the batch draw and the actor's samples")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    run_dir = Path(args.run)
    if not (run_dir / "run.json").exists() or not (run_dir / "state" / "state.json").exists():
        raise SystemExit(f"{args.run}: expected a midas rl run folder with run.json and a checkpoint (state/).")
    saved = json.loads((run_dir / "run.json").read_text())
    tmp = Path(tempfile.mkdtemp())
    try:
        shutil.copytree(run_dir / "state", tmp / "state")
        shutil.copy(run_dir / "metrics.jsonl", tmp / "metrics.jsonl")
        config = apply_overrides(get_preset(saved["preset"]), saved["set"] or [])
        run = Stage2Run(load_policy(saved["base"]), saved["task"], parse_reset(saved["reset"], saved["task"]), [],
                        config, tmp, saved["seed"], quiet=True)
        report(run, args.steps)
    finally:
        shutil.rmtree(tmp)


def report(run: Stage2Run, steps: int) -> None:
    agent, c = run.agent, run.config.stage2
    batch = run._batch()
    embedding, base_chunk = batch["embedding"], batch["base_chunk"]
    base = base_chunk.flatten(1).clamp(-1.0, 1.0)[:, None]  # [B, 1, A']
    from_success = batch["from_success"].bool()
    with torch.no_grad():
        candidates = torch.cat([agent.actor.sample(embedding, base_chunk, c.candidates), base], dim=1)
        features = agent.critics.state_features(embedding)
        q_base = agent.critics.q_from_features(features, base).mean(0)[:, 0]
    at_base = base.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(agent.critics.q_from_features(features, at_base).mean(0).sum(), at_base)
    print(f"{run.task}, seed {run.seed}, after {run.counters.online_env_steps} online chunks; batch of {len(q_base)}"
          f" ({int(from_success.sum())} rows from B_succ), {c.candidates} + 1 candidates, {c.elites} elites,"
          f" {steps} steps")
    print(f"Q(base) mean {q_base.mean():.2f}; |grad_a Q| at the base chunks: L2 {grad.norm(dim=-1).mean():.3f}"
          f" (median {grad.norm(dim=-1).median():.3f}), per value {grad.abs().mean():.4f}\n")
    print("| ascent | step size | elite Q gain | target Q - Q(base): mean | median | max | on B_succ rows |"
          " abs(target - base) per value |")
    print("|---|---|---|---|---|---|---|---|")
    for rule, size in RULES:
        refined, q_before, q_after = refine_elites(agent.critics, embedding, candidates, c.elites, steps, size,
                                                   ascent=rule)
        target = best_refined(refined, q_after)[:, 0]
        with torch.no_grad():
            gain = agent.critics.q_from_features(features, target[:, None]).mean(0)[:, 0] - q_base
        succ = f"{gain[from_success].mean():.3f}" if from_success.any() else "-"
        print(f"| {rule} | {size:g} | {(q_after - q_before).mean():.3f} | {gain.mean():.3f} | {gain.median():.4f} |"
              f" {gain.max():.2f} | {succ} | {(target - base[:, 0]).abs().mean():.3f} |")


if __name__ == "__main__":
    main()
