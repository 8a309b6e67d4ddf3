"""Where do policies fail on a LIBERO task? How often, and how soon, each conjunct of its goal holds in closed loop.

A LIBERO-10 goal is a conjunction of BDDL terms (two objects in the basket; the stove on and the moka pot on it). This
runs `midas eval`'s episodes (the same reset seeds and flow noise) one environment at a time, so a chunk is sampled at
batch 1 where `midas eval` batches ten episodes: float rounding differs, and single episodes can end differently
(the success rate is the same distribution's). It records, at every chunk boundary, which terms hold, and for each
object a term moves whether it was ever lifted 3 cm above where it started (the grasp worked). A policy that fails
with its first term reached fails late; one that never lifts the first object fails at the first grasp.

Run:  python benchmarks/libero_subgoals.py --task libero-10-1 --policy runs/bench/libero-10-1/s0/stage1
          [--policy OTHER ...] [--base] [--episodes 50] [--seed 1000] [--json out.json] [--table out.md]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from midas.config import EnvConfig
from midas.envs.experts import episode_seed
from midas.envs.registry import find_task, make_env
from midas.errors import MidasError
from midas.io import atomic_write_json, atomic_write_text
from midas.policies.folders import default_generalist
from midas.policies.loading import load_policy
from midas.provenance import capture, finish

LIFT_M = 0.03  # an object counts as grasped once its body rose this far above its settled start


def moved_objects(env) -> dict[str, int]:
    """The objects the goal's terms move (``in(butter_1, basket_...)`` -> ``butter_1``) and their state slots."""
    slots = {name: int(key.split("_")[1]) for key, name in env.layout.items() if key.startswith("object_")}
    terms = env.raw.env.parsed_problem["goal_state"]
    return {term[1]: slots[term[1]] for term in terms if len(term) == 3 and term[1] in slots}


def run_episode(env, policy, seed: int, slot_of: dict[str, int], columns: np.ndarray) -> dict:
    """One episode from reset seed ``seed`` with flow noise seeded as `midas eval` seeds it."""
    obs, reset_info = env.reset(seed=seed)
    noise = torch.Generator().manual_seed(seed)
    at_start = env.goal_terms()
    first: dict[str, int | None] = {term: None for term in at_start}
    objects = obs["state"][columns].reshape(-1, 3)  # positions before the first chunk
    start_z = {name: float(objects[slot, 2]) for name, slot in slot_of.items()}
    lift = dict.fromkeys(slot_of, 0.0)
    chunks, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        batch = {"state": torch.from_numpy(obs["state"][None]), "instruction": [obs["instruction"]]}
        with torch.no_grad():
            chunk = policy.sample(batch, torch.randn(policy.noise_shape, generator=noise)[None])[0].numpy()
        obs, _, terminated, truncated, info = env.step_chunk(chunk)
        chunks += 1
        heights = info["step_states"][:, columns].reshape(len(info["step_states"]), -1, 3)[:, :, 2]
        for name, slot in slot_of.items():
            lift[name] = max(lift[name], float(heights[:, slot].max()) - start_z[name])
        for term, holds in env.goal_terms().items():
            if holds and first[term] is None:
                first[term] = chunks
    return {"seed": seed, "init_state": reset_info["init_state"], "success": bool(terminated), "chunks": chunks,
            "at_start": at_start, "at_end": env.goal_terms(), "first_chunk": first, "lift_m": lift}


def summarise(episodes: list[dict]) -> dict:
    n = len(episodes)
    terms = list(episodes[0]["at_start"])
    out = {"episodes": n, "success": sum(e["success"] for e in episodes) / n, "terms": {}, "lifted": {}}
    for term in terms:
        firsts = [e["first_chunk"][term] for e in episodes if e["first_chunk"][term] is not None]
        out["terms"][term] = {"at_start": sum(e["at_start"][term] for e in episodes) / n,
                              "reached": len(firsts) / n, "at_end": sum(e["at_end"][term] for e in episodes) / n,
                              "median_first_chunk": float(np.median(firsts)) if firsts else None}
    for name in episodes[0]["lift_m"]:
        out["lifted"][name] = sum(e["lift_m"][name] >= LIFT_M for e in episodes) / n
    held = [sum(e["at_end"].values()) for e in episodes]
    out["terms_at_end"] = {str(k): held.count(k) for k in range(len(terms) + 1)}
    return out


def table(task: str, instruction: str, report: dict, episodes: int) -> str:
    lines = [f"**{task}** ({instruction!r}), {episodes} episodes from evaluation seed {report['seed']}."
             " Per term: share of episodes where it held at the start / at some chunk boundary / at the end"
             " (median chunk it first held); per moved object: share of episodes that lifted it"
             f" >= {LIFT_M * 100:.0f} cm.", "",
             "| policy | success | " + " | ".join(report["term_names"]) + " | "
             + " | ".join(f"lifted {n}" for n in report["object_names"]) + " |",
             "|---|---|" + "---|" * (len(report["term_names"]) + len(report["object_names"]))]
    for label, s in report["policies"].items():
        cells = [f"{t['at_start']:.0%} / {t['reached']:.0%} / {t['at_end']:.0%}"
                 + (f" ({t['median_first_chunk']:.0f})" if t["median_first_chunk"] is not None else "")
                 for t in s["terms"].values()]
        lifted = [f"{v:.0%}" for v in s["lifted"].values()]
        lines.append(f"| {label} | {s['success']:.0%} | " + " | ".join(cells + lifted) + " |")
    return "\n".join(lines) + "\n"


def measure() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, help="a LIBERO task, e.g. libero-10-1")
    parser.add_argument("--policy", action="append", default=[], help="a policy or run folder (repeatable)")
    parser.add_argument("--base", action="store_true", help="also the generalist midas ships for LIBERO")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1000, help="evaluation seed (midas bench evaluates at 1000 + seed)")
    parser.add_argument("--json", help="write the per-episode records and the summary here")
    parser.add_argument("--table", help="write the markdown table here")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    family, spec = find_task(args.task)
    if family.name != "libero":
        raise MidasError(f"Task {args.task!r} is a {family.title} task: expected a LIBERO task (libero-10-0 ...).")
    if args.episodes <= 0:
        raise MidasError(f"--episodes is {args.episodes}: expected a positive integer.")
    policies = {folder: folder for folder in args.policy}
    if args.base:
        policies["shipped generalist (libero)"] = str(default_generalist("libero"))
    if not policies:
        raise MidasError("Nothing to measure: expected --policy FOLDER (repeatable) or --base.")
    loaded = {label: load_policy(folder) for label, folder in policies.items()}  # a bad folder fails before any run
    env_config = EnvConfig(family="libero")
    env = make_env(spec.name, "full", env_config, seed=args.seed)
    # each object slot holds a position then an orientation: keep the positions
    position_columns = np.concatenate([np.arange(a, a + 3) for name, a, _ in env.spec.parts
                                       if name.startswith("object_")])
    slot_of = moved_objects(env)
    report = {"task": spec.name, "instruction": env.instruction, "seed": args.seed, "lift_m": LIFT_M,
              "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), "term_names": list(env.goal_terms()),
              "object_names": list(slot_of), "policies": {}, "episodes": {}}
    # commit, dirty flag, machine and load, as midas commands record them; the command without this checkout's path
    provenance = capture() | {"command": report["command"]}
    started = time.time()
    for label, policy in loaded.items():
        records = []
        for i in tqdm(range(args.episodes), desc=label[-40:], unit="ep", disable=args.quiet):
            records.append(run_episode(env, policy, episode_seed(args.seed, i), slot_of,
                                       position_columns))
        report["policies"][label] = summarise(records)
        report["episodes"][label] = records
        print(f"{label}: success {report['policies'][label]['success']:.0%}", flush=True)
    env.close()
    report["seconds"] = round(time.time() - started, 1)
    report["provenance"] = finish(provenance)
    text = table(spec.name, env.instruction, report, args.episodes)
    print(text)
    if args.json:
        atomic_write_json(Path(args.json), report)
    if args.table:
        atomic_write_text(Path(args.table), text)


def main() -> None:
    try:
        measure()
    except MidasError as error:  # a bad task or folder: its one sentence, no traceback
        raise SystemExit(f"libero_subgoals: {error}") from None


if __name__ == "__main__":
    main()
