"""Stage II diagnosis: how much of the state the frozen embedding carries, and how much the executed chunk does.

Least-squares linear probes on a ``midas rl`` run's main replay buffer (B_warm, or whatever the state holds), fitted on
a random 70 % of the rows and scored (R^2 per target value) on the rest.

Then, with the run's critics, Q at every main-buffer state for the state's own chunk against chunks taken from
successful episodes: a critic that reads progress off the action scores the borrowed chunks higher.

Run:  python benchmarks/stage2_probe.py --run runs/rl/hi-warm-snapshot
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

from midas.algos.online import stage2_spec
from midas.algos.residual import ResidualAgent
from midas.config import apply_overrides, get_preset
from midas.data.replay import SuccessBalancedReplay
from midas.envs.registry import env_spec


def r2(x: np.ndarray, y: np.ndarray, train: np.ndarray, test: np.ndarray) -> np.ndarray:
    x1 = np.c_[x, np.ones(len(x))]
    weights = np.linalg.lstsq(x1[train], y[train], rcond=None)[0]
    error = ((x1[test] @ weights - y[test]) ** 2).sum(0)
    return 1 - error / ((y[test] - y[test].mean(0)) ** 2).sum(0).clip(1e-9)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True)
    args = parser.parse_args()
    saved = json.loads((Path(args.run) / "run.json").read_text())
    config = apply_overrides(get_preset(saved["preset"]), saved["set"] or [])
    spec = env_spec(config.env)
    replay = SuccessBalancedReplay(stage2_spec(spec.state_dim, 128, spec.chunk_shape), config.replay)
    replay.load(Path(args.run) / "state" / "replay")
    arrays = replay.main.arrays()
    n = len(arrays["state"])
    order = np.random.default_rng(0).permutation(n)
    train, test = order[:int(0.7 * n)], order[int(0.7 * n):]
    state, embedding, chunk = arrays["state"], arrays["embedding"], arrays["chunk"].reshape(n, -1)
    varying = state.std(0) > 1e-6
    print(f"{args.run}: {n} transitions, {varying.sum()} varying state values")
    rows = [("embedding -> state values", r2(embedding, state[:, varying], train, test)),
            ("executed chunk -> state values", r2(chunk, state[:, varying], train, test)),
            ("embedding -> executed chunk values", r2(embedding, chunk, train, test)),
            ("state -> executed chunk values", r2(state, chunk, train, test))]
    print("| probe | mean R^2 | min | max | values with R^2 >= 0.98 |")
    print("|---|---|---|---|---|")
    for name, scores in rows:
        print(f"| {name} | {scores.mean():.2f} | {scores.min():.2f} | {scores.max():.2f} | {(scores >= 0.98).sum()}"
              f" of {len(scores)} |")
    agent = ResidualAgent(embedding.shape[1], (config.env.chunk_size, 4), config.stage2)
    agent.load_tensors(load_file(str(Path(args.run) / "state" / "agent.safetensors")))
    success = replay.success.arrays()
    rng = np.random.default_rng(0)
    with torch.no_grad():
        states = torch.from_numpy(embedding)
        own = agent.critics(states, torch.from_numpy(chunk)[:, None]).mean(0)[:, 0].numpy()
        borrowed = success["chunk"].reshape(len(success["chunk"]), -1)[rng.integers(len(success["chunk"]), size=n)]
        other = agent.critics(states, torch.from_numpy(borrowed)[:, None]).mean(0)[:, 0].numpy()
    print()
    print("| Q (ensemble mean) at the main buffer's states | own chunk | a chunk from a successful episode |")
    print("|---|---|---|")
    print(f"| mean | {own.mean():.1f} | {other.mean():.1f} |")
    print(f"| share of states where the borrowed chunk scores higher | - | {(other > own).mean():.2f} |")


if __name__ == "__main__":
    main()
