"""Where policies fail on a task: success by distance from the demonstration's scene, and how the failures end.

Each policy runs the same evaluation episodes (same reset seeds and flow noise, as ``midas eval``). For every episode
the script keeps the scene's configuration (Meta-World's object and goal positions; the env's ``info["config"]``),
whether it succeeded, and how far the first object slot moved by the end. It reports, per policy:

- success in three bins of the scene's distance from the demonstrations' nearest scene (the bins' edges are the
  evaluation scenes' terciles, the same for every policy), so a K = 1 policy that only works near its one
  demonstration shows it;
- its failures split into "object never moved" (it ends less than --moved metres from where it started), "moved,
  never lifted" (it never rose --moved metres) and "lifted", with the failures' median closest approach of the
  object to the goal where the state holds a goal (Meta-World);
- for the first two policies, the episodes each wins that the other loses (a McNemar-style table);
- with --replay RUN, the Stage II run's own collected and online episodes in the same bins (what its data held).

Run:  python benchmarks/failure_map.py --task hand-insert --demos RUN/demos --policy RUN/stage1 --policy RUN/midas
      [--label BC --label MiDAS] [--replay RUN/midas] [--episodes 50] [--seed 1001] [--json F] [--table F]
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file

from midas.data.episodes import Episode, read_episodes
from midas.config import EnvConfig
from midas.envs.registry import env_spec, with_task_family
from midas.errors import MidasError
from midas.evaluation import evaluate
from midas.io import atomic_write_json, atomic_write_text
from midas.policies.loading import load_policy
from midas.provenance import capture, finish


def first_object(parts: tuple[tuple[str, int, int], ...]) -> int:
    """Index of the x value of the state's first object slot."""
    for name, lo, _ in parts:
        if name.startswith("object"):
            return lo
    raise MidasError("The task's state names no object slot: expected a part named object_*.")


def goal_index(parts: tuple[tuple[str, int, int], ...]) -> int | None:
    """Index of the x value of the state's goal position (Meta-World's), or None where the state has none."""
    return next((lo for name, lo, _ in parts if name == "goal"), None)


def episode_facts(episodes: list[Episode], demo_configs: np.ndarray, x: int, goal: int | None) -> dict[str, np.ndarray]:
    configs = np.stack([np.asarray(ep.config, dtype=np.float64) for ep in episodes])
    distance = np.linalg.norm(configs[:, None, :] - demo_configs[None], axis=-1).min(axis=1)
    moved = np.array([np.linalg.norm(ep.states[-1][x:x + 3] - ep.states[0][x:x + 3]) for ep in episodes])
    lifted = np.array([float((ep.states[:, x + 2] - ep.states[0, x + 2]).max()) for ep in episodes])
    success = np.array([bool(ep.successes.any()) for ep in episodes])
    facts = {"config": configs, "distance": distance, "moved": moved, "lifted": lifted, "success": success,
             "first_state": np.stack([ep.states[0] for ep in episodes])}
    if goal is not None:  # the object's closest approach to the goal over the episode
        facts["closest_to_goal"] = np.array([float(np.linalg.norm(ep.states[:, x:x + 3] - ep.states[:, goal:goal + 3],
                                                                  axis=1).min()) for ep in episodes])
    return facts


def scene_proxy(states: np.ndarray, x: int, goal: int | None) -> np.ndarray:
    """The scene as the state shows it at a reset: the first object's position, and the goal's where ``goal`` is
    given (Meta-World's configuration is those positions up to fixed offsets, so distances between scenes agree)."""
    parts = [states[:, x:x + 3]] + ([states[:, goal:goal + 3]] if goal is not None else [])
    return np.concatenate(parts, axis=1).astype(np.float64)


def replay_episodes(run: Path, demos: list[Episode], warmup_chunks: int) -> dict[str, np.ndarray]:
    """First state, success and phase ("collect" or "online") of every rollout in a Stage II run's main buffer.

    Rows are taken in the order they were added (a full ring buffer is read from its oldest row): the
    demonstrations' chunks first (where the agent keeps them there; they are recognised by their states), then the
    episodes; an episode starts wherever a row's state is not the previous row's next state. Episodes that start
    within the first ``warmup_chunks`` rollout rows are B_warm's collection.
    """
    folder = run / "state" / "replay"
    try:
        data = load_file(str(folder / "main.safetensors"))
        counters = json.loads((folder / "replay.json").read_text())["main"]
        oldest = int(counters["next"]) if int(counters["size"]) == int(counters["capacity"]) else 0
    except (OSError, ValueError, KeyError, TypeError, SafetensorError):
        raise MidasError(f"{str(run)!r} has no replay buffer that can be read (state/replay/main.safetensors and"
                         " replay.json): expected a Stage II run folder (midas rl) that has started.") from None
    # a full ring buffer holds its oldest row at its write position
    states, next_states, terminal = (np.roll(data[name], -oldest, axis=0)
                                     for name in ("state", "next_state", "terminal"))
    terminal = terminal > 0.5
    demo_frames = {frame.tobytes() for ep in demos for frame in ep.states}
    first = 0
    while first < len(states) and states[first].tobytes() in demo_frames:
        first += 1
    states, next_states, terminal = states[first:], next_states[first:], terminal[first:]
    starts = np.ones(len(states), dtype=bool)
    starts[1:] = np.abs(states[1:] - next_states[:-1]).max(axis=1) > 1e-6
    index = np.flatnonzero(starts)
    ends = np.append(index[1:], len(states))
    return {"state": states[index], "success": np.array([terminal[a:b].any() for a, b in zip(index, ends)]),
            "online": index >= warmup_chunks}


def bin_counts(bins: np.ndarray, success: np.ndarray, count: int) -> list[dict[str, int]]:
    """Episodes and successes in each of ``count`` distance bins (``bins`` as np.digitize gives them)."""
    return [{"episodes": int((bins == b).sum()), "successes": int(success[bins == b].sum())} for b in range(count)]


def replay_rows(run: Path, demos: list[Episode], eval_facts: dict[str, np.ndarray], edges: np.ndarray, x: int,
                goal: int | None) -> dict:
    """The run's collected and online episodes, won / run, in the evaluation's distance bins. Their scenes are known
    only from their first states, so distances use :func:`scene_proxy`; the record says whether the proxy gives the
    evaluation scenes the same distances as their configurations (then the bins are the same)."""
    try:
        config = json.loads((run / "config.json").read_text())["config"]
        algorithm = config["stage2"]["algorithm"]
        stage2, dice_rl = config["stage2"], config.get("dice_rl", {})
        warmup = stage2["warmup_env_steps"] if algorithm == "midas" else dice_rl["collect_env_steps"]
    except (OSError, ValueError, KeyError, TypeError):
        raise MidasError(f"{str(run / 'config.json')!r} is missing or names no Stage II algorithm and collection size:"
                         " expected the config.json of a midas rl run.") from None
    rollouts = replay_episodes(run, demos, warmup)
    demo_states = np.stack([ep.states[0] for ep in demos])

    def distances(states: np.ndarray, goal_part: int | None) -> np.ndarray:
        demo_scenes = scene_proxy(demo_states, x, goal_part)
        return np.linalg.norm(scene_proxy(states, x, goal_part)[:, None] - demo_scenes[None], axis=-1).min(axis=1)

    # the object alone, or with the goal, whichever gives the evaluation scenes their configuration distances
    # (a task whose goal moves with its object, as door-unlock's, has a configuration of the object alone)
    choices = [None] + ([goal] if goal is not None else [])
    matches = [g for g in choices
               if np.allclose(distances(eval_facts["first_state"], g), eval_facts["distance"], atol=1e-3)]
    goal_part = matches[0] if matches else choices[-1]
    bins = np.digitize(distances(rollouts["state"], goal_part), edges)
    rows = {phase: bin_counts(bins[mask], rollouts["success"][mask], len(edges) + 1)
            for phase, mask in (("collect", ~rollouts["online"]), ("online", rollouts["online"]))}
    return {"run": str(run), "algorithm": algorithm, "proxy_matches_config_distance": bool(matches), **rows}


def summarise(facts: dict[str, np.ndarray], edges: np.ndarray, threshold: float) -> dict:
    by_bin = bin_counts(np.digitize(facts["distance"], edges), facts["success"], len(edges) + 1)
    failed, moved, lifted = ~facts["success"], facts["moved"] >= threshold, facts["lifted"] >= threshold
    summary = {"successes": int(facts["success"].sum()), "episodes": len(facts["success"]), "by_distance": by_bin,
               "failed_object_still": int((failed & ~moved).sum()),
               "failed_object_moved_not_lifted": int((failed & moved & ~lifted).sum()),
               "failed_object_lifted": int((failed & moved & lifted).sum())}
    if "closest_to_goal" in facts and failed.any():
        summary["failed_median_closest_to_goal"] = float(np.median(facts["closest_to_goal"][failed]))
    return summary


def table(labels: list[str], summaries: list[dict], edges: np.ndarray, paired: dict | None,
          replay: dict | None = None) -> str:
    bounds = [f"< {edges[0]:.3f}", *[f"{a:.3f}-{b:.3f}" for a, b in zip(edges, edges[1:])], f">= {edges[-1]:.3f}"]
    lines = ["| policy | success | " + " | ".join(f"distance {b}" for b in bounds)
             + " | failed: object never moved | moved, never lifted | lifted | failed: median closest approach to"
             " the goal (m) |", "|---" * (7 + len(edges)) + "|"]
    def cells(by_bin: list[dict[str, int]]) -> str:
        return " | ".join(f"{b['successes']}/{b['episodes']}" for b in by_bin)

    for label, s in zip(labels, summaries):
        lines.append(f"| {label} | {s['successes']}/{s['episodes']} | {cells(s['by_distance'])}"
                     f" | {s['failed_object_still']} | {s['failed_object_moved_not_lifted']}"
                     f" | {s['failed_object_lifted']} | {s.get('failed_median_closest_to_goal', float('nan')):.3f} |")
    if replay:
        for phase in ("collect", "online"):
            won, run = sum(b["successes"] for b in replay[phase]), sum(b["episodes"] for b in replay[phase])
            lines.append(f"| {replay['algorithm']} run's {phase} episodes (won / run) | {won}/{run} | "
                         f"{cells(replay[phase])} | | | | |")
    text = "\n".join(lines) + "\n"
    if replay and not replay["proxy_matches_config_distance"]:
        text += ("\n(The run's episodes are binned by their first states' object and goal positions, which do not give"
                 " the evaluation scenes their configuration distances here: their bins are approximate.)\n")
    if paired:
        a, b = labels[:2]
        text += (f"\n| | {b} wins | {b} fails |\n|---|---|---|\n| {a} wins | {paired['both']} | {paired['only_a']} |\n"
                 f"| {a} fails | {paired['only_b']} | {paired['neither']} |\n")
    return text


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--demos", required=True, help="the demonstrations the policies were adapted from")
    parser.add_argument("--policy", action="append", required=True, help="a policy or run folder (repeat)")
    parser.add_argument("--label", action="append", help="a name for each --policy, in order")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1000, help="evaluation seed (the bench's is 1000 + seed)")
    parser.add_argument("--reset", default="full")
    parser.add_argument("--moved", type=float, default=0.02,
                        help="metres the object must move (or rise) to count as moved (or lifted)")
    parser.add_argument("--replay", help="a Stage II run folder: also count its collected and online episodes, won"
                                         " and run, in the same distance bins (from its replay buffer)")
    parser.add_argument("--json", help="write the per-episode facts, the summaries and the provenance here")
    parser.add_argument("--table", help="write the markdown table here")
    parser.add_argument("--quiet", action="store_true")
    return parser.parse_args(argv)


def measure(args: argparse.Namespace) -> tuple[str, dict]:
    provenance = capture() | {"command": shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]])}
    labels = args.label or [Path(p).name for p in args.policy]
    if len(labels) != len(args.policy):
        raise MidasError(f"{len(labels)} --label for {len(args.policy)} --policy: expected one label per policy.")
    demos = read_episodes(args.demos)
    demo_configs = np.stack([np.asarray(ep.config, dtype=np.float64) for ep in demos])
    if demo_configs.shape[1] == 0:
        raise MidasError(f"The demonstrations in {args.demos!r} carry no scene configuration: expected episodes of a"
                         " family whose resets record one (Meta-World's object and goal positions).")
    env_config = with_task_family(EnvConfig(), args.task)
    parts = env_spec(env_config).parts
    x, goal = first_object(parts), goal_index(parts)
    facts = []
    for folder in args.policy:
        recorded: list[Episode] = []
        evaluate(load_policy(folder), args.task, episodes=args.episodes, reset=args.reset, seed=args.seed,
                 env_config=env_config, quiet=args.quiet, record=recorded)
        facts.append(episode_facts(recorded, demo_configs, x, goal))
    edges = np.quantile(facts[0]["distance"], [1 / 3, 2 / 3])
    summaries = [summarise(f, edges, args.moved) for f in facts]
    replay = replay_rows(Path(args.replay), demos, facts[0], edges, x, goal) if args.replay else None
    paired = None
    if len(facts) >= 2:
        a, b = facts[0]["success"], facts[1]["success"]
        paired = {"both": int((a & b).sum()), "only_a": int((a & ~b).sum()), "only_b": int((~a & b).sum()),
                  "neither": int((~a & ~b).sum())}
    record = {"task": args.task, "seed": args.seed, "episodes": args.episodes, "distance_edges": edges.tolist(),
              "demo_configs": demo_configs.tolist(),
              "policies": [{"label": label, "folder": str(folder), "summary": s,
                            "episodes": {k: v.tolist() for k, v in f.items() if k != "first_state"}}
                           for label, folder, s, f in zip(labels, args.policy, summaries, facts)],
              "paired": paired, "replay": replay, "provenance": finish(provenance)}
    return table(labels, summaries, edges, paired, replay), record


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        text, record = measure(args)
    except MidasError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.json:
        atomic_write_json(Path(args.json), record)
    if args.table:
        atomic_write_text(Path(args.table), text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
