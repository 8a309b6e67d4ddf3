"""Stage II diagnosis: how far does the adapted policy's chunk sit from pi_base^K's, per action dimension?

From a ``midas rl`` run folder (its latest checkpoint, copied first so the run is untouched): over states drawn from its
replay (success-balanced, as the updates draw them), the gap, i.e. the mean |pi_RL chunk - base chunk|, for x, y, z
and the gripper, and the share of arm values at the trust-region bound. With ``--episodes N``, also N evaluation
episodes on the same initial states (the run's evaluation seed) of pi_RL^K (the actor's mean chunk, as evaluations
act), of pi_RL^K sampling its chunks (as the online episodes act) and of pi_base^K alone. With ``--online-episodes N``,
N more episodes of the run's own training loop (``Stage2Run.run_episode``: its environment, the next training resets,
sampled chunks) on the copy, with no updates: the final policy measured the way the online success rate is.

Run:  python benchmarks/stage2_action_gap.py --run runs/bench/ml45/box-close/s1/midas-trust-region [--episodes 20]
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
from midas.evaluation import EVAL_SEED_OFFSET, evaluate
from midas.policies.loading import load_policy

DIMENSIONS = ("x", "y", "z", "gripper")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="a midas rl run folder with a checkpoint (state/)")
    parser.add_argument("--batches", type=int, default=8, help="replay batches to average over")
    parser.add_argument("--episodes", type=int, default=0, help="evaluation episodes of pi_RL^K and pi_base^K (0: none)")
    parser.add_argument("--online-episodes", type=int, default=0,
                        help="training-loop episodes of the final policy, no updates (0: none)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if not (Path(args.run) / "run.json").exists() or not (Path(args.run) / "state" / "state.json").exists():
        raise SystemExit(f"{args.run}: expected a midas rl run folder with run.json and a checkpoint (state/).")
    saved = json.loads((Path(args.run) / "run.json").read_text())  # the midas rl arguments
    tmp = Path(tempfile.mkdtemp())
    try:
        shutil.copytree(Path(args.run) / "state", tmp / "state")
        shutil.copy(Path(args.run) / "metrics.jsonl", tmp / "metrics.jsonl")
        config = apply_overrides(get_preset(saved["preset"]), saved["set"] or [])
        run = Stage2Run(load_policy(saved["base"]), saved["task"], parse_reset(saved["reset"], saved["task"]), [],
                        config, tmp, saved["seed"], quiet=True)
        report(run, args)
    finally:
        shutil.rmtree(tmp)


def report(run: Stage2Run, args: argparse.Namespace) -> None:
    agent, radius = run.agent, run.config.stage2.trust_region
    gaps, at_bound = [], []
    for _ in range(args.batches):
        batch = run._batch()
        with torch.no_grad():
            chunk, _ = agent.act(batch["embedding"], batch["base_chunk"], deterministic=True)
        gap = (chunk - batch["base_chunk"].clamp(-1, 1)).abs()  # [B, C, A]
        gaps.append(gap.mean((0, 1)))
        if radius:
            at_bound.append((gap[..., :3] > 0.99 * radius).float().mean())
    gap = torch.stack(gaps).mean(0)
    gripper = "gripper free" if run.config.stage2.trust_region_gripper_free else "gripper capped too"
    region = f"trust region {radius}, {gripper}" if radius else "no trust region"
    print(f"{run.task}, seed {run.seed}, after {run.counters.online_env_steps} online chunks ({region}):")
    print("| " + " | ".join(f"gap {d}" for d in DIMENSIONS) + " | arm values at the bound |")
    print("|---" * (len(DIMENSIONS) + 1) + "|")
    bound = f"{100 * torch.stack(at_bound).mean():.1f} %" if at_bound else "-"
    print("| " + " | ".join(f"{g:.3f}" for g in gap.tolist()) + f" | {bound} |")
    if args.episodes:
        seed = EVAL_SEED_OFFSET + run.seed
        for name, policy in (("pi_RL^K", run.policy()), ("pi_RL^K sampling", run.policy(deterministic=False)),
                             ("pi_base^K", run.base.policy)):
            result = evaluate(policy, run.task, args.episodes, run.reset, seed=seed, env_config=run.config.env,
                              quiet=True)
            print(f"{name}: {100 * result.success_rate:.0f} % of {args.episodes} episodes (evaluation seed {seed})")
    if args.online_episodes:
        first = run.counters.episodes
        wins = sum(run.run_episode(use_actor=True)["success"] for _ in range(args.online_episodes))
        print(f"pi_RL^K in the training loop: {100 * wins / args.online_episodes:.0f} % of {args.online_episodes} episodes"
              f" (training resets {first}-{first + args.online_episodes - 1}, no updates)")


if __name__ == "__main__":
    main()
