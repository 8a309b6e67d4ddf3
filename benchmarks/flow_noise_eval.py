"""Success of a flow policy with its flow noise scaled: is the sampling's spread what fails the closed loop?

A flow-matching policy turns Gaussian noise into a chunk; ``midas eval`` draws that noise at scale 1. At scale 0 every
chunk comes from zero noise (one fixed, mode-like sample per state). Episodes, resets and seeds are ``midas eval``'s
(the same evaluation seed gives the same scenes at every scale), so the scales compare paired.

Run:  python benchmarks/flow_noise_eval.py --policy runs/bench/libero-10-1/s0/stage1 --task libero-10-1 \\
          --scale 1 --scale 0 [--episodes 20] [--seed 1000] [--json noise.json]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from midas.config import EnvConfig
from midas.envs.registry import find_task
from midas.errors import MidasError
from midas.evaluation import evaluate
from midas.io import atomic_write_json
from midas.policies.loading import load_policy
from midas.provenance import capture_script, finish


class ScaledNoise:
    """``policy`` with its flow noise multiplied by ``scale``."""

    def __init__(self, policy, scale: float):
        self.policy, self.scale, self.noise_shape = policy, scale, policy.noise_shape

    def sample(self, obs, noise):
        return self.policy.sample(obs, noise * self.scale)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="a policy or run folder")
    parser.add_argument("--task", required=True, help="task name (Meta-World or LIBERO)")
    parser.add_argument("--scale", type=float, action="append", required=True, help="a noise scale (repeatable)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000, help="evaluation seed (midas eval's)")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    provenance = capture_script()  # commit, dirty flag, machine and load, as midas commands record them
    try:
        family, task = find_task(args.task)
        if any(s < 0 for s in args.scale):
            raise MidasError(f"--scale {min(args.scale)}: expected scales >= 0.")
        policy = load_policy(args.policy)
        rows = []
        for scale in args.scale:
            result = evaluate(ScaledNoise(policy, scale), task.name, args.episodes, "full", args.seed,
                              env_config=EnvConfig(family=family.name), quiet=True)
            rows.append({"scale": scale, **result.to_dict()})
            print(f"| {args.policy} | noise x {scale:g} | {result.success_rate:.0%} "
                  f"({round(result.success_rate * args.episodes)} of {args.episodes}) | {result.mean_length:.0f} |")
    except MidasError as error:
        raise SystemExit(f"flow_noise_eval: {error}") from None
    if args.json:
        atomic_write_json(Path(args.json), {"policy": args.policy, "task": task.name, "episodes": args.episodes,
                                            "seed": args.seed, "results": rows, "provenance": finish(provenance)})


if __name__ == "__main__":
    main()
