"""Speed of the LIBERO-Long chunked env (state observations, no cameras): build, reset, primitive steps per second.

Run (with the libero extra):  python benchmarks/libero_speed.py --out results/libero/speed.md
Per task: one env built, then ``--episodes`` resets (init states drawn by seed) each followed by ``--chunks`` chunks
of small random actions through ``step_chunk``. Both wall-clock and process CPU time are reported: on a shared
machine the wall-clock says more about the other jobs than about the env.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from midas.config import EnvConfig
from midas.envs.libero_tasks import LIBERO_10
from midas.envs.registry import make_env
from midas.io import atomic_write_text


class Clock:
    def __init__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def lap(self) -> tuple[float, float]:
        wall, cpu = time.perf_counter(), time.process_time()
        out = (wall - self.wall, cpu - self.cpu)
        self.wall, self.cpu = wall, cpu
        return out


def measure(task: str, episodes: int, chunks: int, seed: int) -> dict:
    clock = Clock()
    env = make_env(task, "full", EnvConfig(family="libero"), seed=seed)
    build = clock.lap()
    rng = np.random.default_rng(seed)
    resets, steps, stepping = [0.0, 0.0], 0, [0.0, 0.0]
    for episode in range(episodes):
        clock.lap()
        env.reset(seed=seed + episode)
        resets = [a + b for a, b in zip(resets, clock.lap())]
        for _ in range(chunks):
            _, _, terminated, truncated, info = env.step_chunk(rng.uniform(-0.3, 0.3, env.spec.chunk_shape))
            steps += info["steps"]
            if terminated or truncated:
                break
        stepping = [a + b for a, b in zip(stepping, clock.lap())]
    env.close()
    return {"task": task, "build_wall_s": build[0], "build_cpu_s": build[1], "reset_wall_s": resets[0] / episodes,
            "reset_cpu_s": resets[1] / episodes, "steps": steps, "steps_per_wall_s": steps / stepping[0],
            "steps_per_cpu_s": steps / stepping[1]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=",".join(LIBERO_10))
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--chunks", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/libero/speed.md")
    args = parser.parse_args()
    rows = []
    for task in args.tasks.split(","):
        rows.append(measure(task, args.episodes, args.chunks, args.seed))
        r = rows[-1]
        print(f"{task}: build {r['build_wall_s']:.1f} s, reset {r['reset_wall_s']:.2f} s, {r['steps_per_wall_s']:.0f}"
              f" steps/s wall, {r['steps_per_cpu_s']:.0f} steps/s CPU", flush=True)
    load = os.getloadavg()[0]
    command = (f"python benchmarks/libero_speed.py --tasks {args.tasks} --episodes {args.episodes} --chunks"
               f" {args.chunks} --seed {args.seed} --out {args.out}")
    lines = [
        "# LIBERO-Long chunked env: speed (state observations, no cameras)",
        "",
        f"Command: `{command}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores shared with other jobs (load {load:.1f} at the"
        f" end), Python {platform.python_version()}; date {time.strftime('%Y-%m-%d')}.  ",
        f"{args.episodes} resets per task, each followed by up to {args.chunks} chunks of 10 uniform random actions in"
        " [-0.3, 0.3]. Reset = LIBERO's reset, the init state and 10 settling steps. CPU = process time.",
        "",
        "| task | build s (wall / CPU) | reset s (wall / CPU) | steps/s wall | steps/s CPU |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['task']} | {r['build_wall_s']:.1f} / {r['build_cpu_s']:.1f} | {r['reset_wall_s']:.2f} /"
                     f" {r['reset_cpu_s']:.2f} | {r['steps_per_wall_s']:.0f} | {r['steps_per_cpu_s']:.0f} |")
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("steps_per_wall_s", "steps_per_cpu_s")}
    lines.append(f"| mean | | | {mean['steps_per_wall_s']:.0f} | {mean['steps_per_cpu_s']:.0f} |")
    atomic_write_text(Path(args.out), "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
