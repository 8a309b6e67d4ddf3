"""Where each LIBERO scene puts the robot: the world-frame offsets that midas's LIBERO state carries.

The LIBERO state (midas.envs.libero_env) holds the gripper and object positions in the world frame. LIBERO mounts the
Panda at a different place in each scene family (the floor of LIBERO-Object, the kitchen table of LIBERO-Spatial,
the living-room table of half of LIBERO-Long), so the same arm pose has different coordinates from one suite to the
next. This reports, per task, the robot base's world position, the gripper's start in the world and relative to the
base, and the height of the objects' start above the base, from one reset (init state 0).

Run:  python benchmarks/libero_frames.py [--tasks LIBERO-10,LIBERO-Object,LIBERO-Spatial] [--json F] [--table F]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from midas.config import EnvConfig
from midas.envs.registry import make_env
from midas.errors import MidasError
from midas.io import atomic_write_json, atomic_write_text
from midas.provenance import capture, finish

BASE_BODY = "robot0_base"


def scene_frame(task: str) -> dict:
    """The robot base, the gripper start and the objects' start heights of ``task``'s init state 0."""
    import mujoco  # with the libero extra

    env = make_env(task, "fixed:0", EnvConfig(family="libero"))
    try:
        obs, _ = env.reset(seed=0)
        model, data = env.raw.env.sim.model._model, env.raw.env.sim.data._data
        base = np.array(data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY)], dtype=float)
        state = obs["state"].astype(float)
        starts = {name: start for name, start, _ in env.spec.parts}
        z = [state[starts[key] + 2] for key in env.layout if key.startswith("object_")]  # filled slots only
        return {"task": task, "instruction": env.instruction, "base": base.round(4).tolist(),
                "gripper_world": state[0:3].round(4).tolist(),
                "gripper_from_base": (state[0:3] - base).round(4).tolist(),
                "object_z_from_base": [round(min(z) - base[2], 4), round(max(z) - base[2], 4)]}
    finally:
        env.close()


def table(rows: list[dict]) -> str:
    lines = ["| task | robot base (world, m) | gripper start (world) | gripper start - base | objects' z - base z |",
             "|---|---|---|---|---|"]
    fmt = lambda v: "(" + ", ".join(f"{x:.3f}" for x in v) + ")"  # noqa: E731
    for r in rows:
        lo, hi = r["object_z_from_base"]
        lines.append(f"| {r['task']} | {fmt(r['base'])} | {fmt(r['gripper_world'])} | {fmt(r['gripper_from_base'])}"
                     f" | {lo:.3f} to {hi:.3f} |")
    return "\n".join(lines) + "\n"


def measure() -> None:
    from midas.envs.libero_tasks import SPLITS, get_task

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="LIBERO-10,LIBERO-Object,LIBERO-Spatial",
                        help="comma-separated LIBERO splits or tasks")
    parser.add_argument("--json", help="write the rows and the provenance here")
    parser.add_argument("--table", help="write the markdown table here")
    args = parser.parse_args()
    tasks = []
    for item in filter(None, (t.strip() for t in args.tasks.split(","))):
        tasks.extend(SPLITS[item] if item in SPLITS else [get_task(item).name])
    provenance = capture() | {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])}
    rows = []
    for task in tasks:
        rows.append(scene_frame(task))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    text = table(rows)
    print(text)
    if args.json:
        atomic_write_json(Path(args.json), {"rows": rows, "provenance": finish(provenance)})
    if args.table:
        atomic_write_text(Path(args.table), text)


def main() -> None:
    try:
        measure()
    except MidasError as error:
        raise SystemExit(f"libero_frames: {error}") from None


if __name__ == "__main__":
    main()
