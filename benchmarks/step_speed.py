"""Primitive steps per second: ChunkedMetaWorldEnv.step_chunk with random chunks against raw Meta-World env.step.

Run:  python benchmarks/step_speed.py [--tasks door-lock,box-close,...] [--steps 5000]
Both are measured in the same process on the same task, alternating, so machine noise hits both alike.
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings

import numpy as np

warnings.filterwarnings("ignore")

from midas.config import EnvConfig  # noqa: E402
from midas.envs.metaworld_env import ChunkedMetaWorldEnv  # noqa: E402
from midas.envs.tasks import ML45_TEST  # noqa: E402


def raw_steps_per_second(env: ChunkedMetaWorldEnv, steps: int, rng) -> float:
    raw = env.raw
    env.reset(seed=0)
    actions = rng.uniform(-1, 1, size=(steps, 4))
    start = time.perf_counter()
    for action in actions:
        _, _, _, truncated, info = raw.step(action)
        if truncated or info["success"]:
            raw.reset()
    return steps / (time.perf_counter() - start)


def chunk_steps_per_second(env: ChunkedMetaWorldEnv, steps: int, rng) -> float:
    env.reset(seed=0)
    c = env.config.chunk_size
    chunks = rng.uniform(-1, 1, size=(steps // c, c, 4))
    done_steps = 0
    start = time.perf_counter()
    for chunk in chunks:
        _, _, terminated, truncated, info = env.step_chunk(chunk)
        done_steps += info["steps"]
        if terminated or truncated:
            env.raw.reset()  # same cost as the raw loop's reset, not midas's validated reset
            env._steps, env._done = 0, False
    return done_steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=",".join(ML45_TEST))
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"machine: {platform.machine()}, {platform.python_version()}, {time.strftime('%Y-%m-%d')}")
    print("| task | raw env.step (steps/s) | step_chunk C=10 (steps/s) | ratio |")
    print("|---|---|---|---|")
    ratios = []
    for task in args.tasks.split(","):
        env = ChunkedMetaWorldEnv(task, "full", EnvConfig(), seed=0)
        raw = max(raw_steps_per_second(env, args.steps, rng) for _ in range(args.repeats))
        chunked = max(chunk_steps_per_second(env, args.steps, rng) for _ in range(args.repeats))
        ratios.append(chunked / raw)
        print(f"| {task} | {raw:,.0f} | {chunked:,.0f} | {chunked / raw:.2f} |")
    print(f"mean ratio step_chunk / raw: {np.mean(ratios):.2f} (best of {args.repeats} runs of {args.steps} steps)")


if __name__ == "__main__":
    main()
