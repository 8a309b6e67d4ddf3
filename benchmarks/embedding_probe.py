"""Does a policy's embedding encode the scene? A linear probe from the embedding to each scene value.

Stage II's residual actor and critics see pi_base^K's mean-pooled embedding (``policy.embed``), not the state. If the
scene (Meta-World's object and goal positions, the env's ``info["config"]``) cannot be read from it, the actor cannot
correct the base chunk for scenes unlike the demonstration's. The script resets the task to --scenes initial scenes
(reset seeds as ``midas eval`` draws them), embeds each first observation, and fits a ridge regression from the
embedding to each scene value that varies by a millimetre or more, 5-fold cross-validated; the raw state is probed
the same way as a control. Only resets, no episodes: seconds on a CPU.

Run:  python benchmarks/embedding_probe.py --task door-unlock --policy RUN/stage1 [--scenes 300] [--seed 1000]
      [--ridge 1e-3] [--json F]
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from midas.config import EnvConfig
from midas.envs.experts import episode_seed
from midas.envs.registry import make_env, with_task_family
from midas.errors import MidasError
from midas.io import atomic_write_json
from midas.policies.loading import load_policy
from midas.provenance import capture, finish

FOLDS = 5


def ridge_cv(features: np.ndarray, target: np.ndarray, ridge: float, folds: int = FOLDS) -> tuple[float, float]:
    """Cross-validated R^2 and RMSE of a ridge regression on standardised features (folds by index modulo)."""
    index = np.arange(len(target))
    prediction = np.zeros_like(target)
    for fold in range(folds):
        test = index % folds == fold
        train = ~test
        mean, std = features[train].mean(axis=0), features[train].std(axis=0) + 1e-8
        a, b = (features[train] - mean) / std, (features[test] - mean) / std
        offset = target[train].mean()
        weights = np.linalg.solve(a.T @ a + ridge * len(a) * np.eye(a.shape[1]), a.T @ (target[train] - offset))
        prediction[test] = b @ weights + offset
    residual = ((prediction - target) ** 2).sum()
    return float(1 - residual / ((target - target.mean()) ** 2).sum()), float(np.sqrt(residual / len(target)))


def scenes(task: str, count: int, seed: int) -> tuple[np.ndarray, np.ndarray, str]:
    """First states [N, S], scene configurations [N, D] and the instruction of ``count`` resets."""
    env = make_env(task, "full", with_task_family(EnvConfig(), task), seed=seed)
    states, configs = [], []
    for i in range(count):
        obs, info = env.reset(seed=episode_seed(seed, i))
        states.append(obs["state"])
        configs.append(info["config"])
    env.close()
    return np.stack(states), np.stack(configs).astype(np.float64), obs["instruction"]


def probe(policy, states: np.ndarray, configs: np.ndarray, instruction: str, ridge: float) -> list[dict]:
    obs = {"state": torch.from_numpy(states).float(), "instruction": [instruction] * len(states)}
    with torch.no_grad():
        embedding = policy.embed(obs).double().numpy()
    rows = []
    for k in range(configs.shape[1]):
        target = configs[:, k]
        if target.std() < 1e-3:  # a value the task hardly varies (under a millimetre)
            continue
        r2_embedding, rmse_embedding = ridge_cv(embedding, target, ridge)
        r2_state, rmse_state = ridge_cv(states.astype(np.float64), target, ridge)
        rows.append({"value": k, "std": float(target.std()), "embedding_r2": r2_embedding,
                     "embedding_rmse": rmse_embedding, "state_r2": r2_state, "state_rmse": rmse_state})
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| scene value | std (cm) | embedding: R^2 / RMSE (cm) | raw state: R^2 / RMSE (cm) |",
             "|---|---|---|---|"]
    lines += [f"| config[{r['value']}] | {r['std'] * 100:.1f} | {r['embedding_r2']:.3f} /"
              f" {r['embedding_rmse'] * 100:.2f} | {r['state_r2']:.3f} / {r['state_rmse'] * 100:.2f} |" for r in rows]
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--policy", required=True, help="a generalist, Stage I or run folder with an embedding")
    parser.add_argument("--scenes", type=int, default=300, help=f"initial scenes (at least {2 * FOLDS})")
    parser.add_argument("--seed", type=int, default=1000, help="evaluation seed whose reset seeds are used")
    parser.add_argument("--ridge", type=float, default=1e-3, help="ridge penalty per sample, on standardised features")
    parser.add_argument("--json", help="write the rows and the provenance here")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    provenance = capture() | {"command": shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])}
    try:
        if args.scenes < 2 * FOLDS:
            raise MidasError(f"--scenes is {args.scenes}: expected at least {2 * FOLDS} for {FOLDS}-fold validation.")
        policy = load_policy(args.policy)
        if not hasattr(policy, "embed"):
            raise MidasError(f"{args.policy!r} holds a policy without an embedding: expected a generalist or Stage I"
                             " policy.")
        states, configs, instruction = scenes(args.task, args.scenes, args.seed)
        rows = probe(policy, states, configs, instruction, args.ridge)
    except MidasError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.json:
        atomic_write_json(Path(args.json), {"task": args.task, "policy": args.policy, "scenes": args.scenes,
                                            "seed": args.seed, "ridge": args.ridge, "rows": rows,
                                            "provenance": finish(provenance)})
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
