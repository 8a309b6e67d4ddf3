"""How much does a flow policy's chunk depend on its initial noise? (What DSRL steers and B_warm's action variety.)

At states from a run's replay (or a demonstration dataset), sample the policy from many noises per state and report
the std of the chunk across noises (mean over states and values) beside the std of the mean chunk across states, and
the change between the all -1 and all +1 noises.

Run:  python benchmarks/noise_sensitivity.py --replay RUN/state/replay --task TASK --policy POLICY [--policy POLICY2 ...]
      python benchmarks/noise_sensitivity.py --demos DEMOS --task TASK --policy POLICY ...  (states of demonstrations)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from safetensors.numpy import load_file

from midas.data.episodes import read_episodes
from midas.envs.tasks import get_task
from midas.policies.loading import load_policy


def sensitivity(policy, states: np.ndarray, instruction: str, noises: int, seed: int) -> dict[str, float]:
    n = len(states)
    obs = {"state": torch.from_numpy(states).repeat_interleave(noises, 0), "instruction": [instruction] * (n * noises)}
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        chunks = policy.sample(obs, torch.randn(n * noises, *policy.noise_shape, generator=g))
        chunks = chunks.view(n, noises, -1)
        ones = torch.ones(n * noises, *policy.noise_shape)
        plus, minus = policy.sample(obs, ones).view(n, noises, -1)[:, 0], policy.sample(obs, -ones).view(n, noises, -1)[:, 0]
    return {"across_noise": chunks.std(1).mean().item(), "across_states": chunks.mean(1).std(0).mean().item(),
            "plus_minus": (plus - minus).abs().mean().item()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--replay", help="a midas rl run's state/replay folder (its states are used)")
    source.add_argument("--demos", help="a demonstration dataset (midas demos; its episodes' states are used)")
    parser.add_argument("--task", required=True)
    parser.add_argument("--policy", action="append", required=True, help="policy folder ('default': the generalist)")
    parser.add_argument("--states", type=int, default=20)
    parser.add_argument("--noises", type=int, default=64)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.replay:
        pool = load_file(str(Path(args.replay) / "main.safetensors"))["state"]
    else:
        pool = np.concatenate([episode.states for episode in read_episodes(args.demos)])
    states = pool[np.random.default_rng(0).choice(len(pool), args.states, replace=False)]
    instruction = get_task(args.task).instruction
    where = f"--replay {args.replay}" if args.replay else f"--demos {args.demos}"
    print(f"`python benchmarks/noise_sensitivity.py {where} --task {args.task} "
          + " ".join(f"--policy {p}" for p in args.policy) + "`\n")
    print(f"{args.states} states from the {'replay' if args.replay else 'demonstrations'}, {args.noises} noises each; chunk values in [-1, 1].\n")
    print("| policy | std across noises at a state | std of the mean chunk across states | chunk(+1) - chunk(-1) |")
    print("|---|---|---|---|")
    for name in args.policy:
        policy = load_policy(None if name == "default" else name)
        r = sensitivity(policy, states, instruction, args.noises, seed=0)
        print(f"| {name} | {r['across_noise']:.4f} | {r['across_states']:.4f} | {r['plus_minus']:.4f} |")


if __name__ == "__main__":
    main()
