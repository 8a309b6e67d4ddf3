"""Stage I success against K: the analog of the paper's "Per-task BC success" table, plus zero-shot and from-scratch rows.

For every task and seed, ``midas demos`` collects 5 scripted demonstrations from the near-reset distribution; Stage I
(``midas bc``) trains on the first K of them (so K = 1 is contained in K = 3 and 5); ``midas eval`` runs 50 episodes
from the same distribution with an evaluation seed (1000 + seed) that no demonstration used. Every step is a CLI call,
recorded in the results; finished steps are skipped, so an interrupted table resumes.

Run:  python benchmarks/stage1_table.py --reset full --out results/stage1 [--tasks ML45-test] [--ks 1,3,5]
          [--seeds 0,1,2] [--episodes 50] [--workers 2] [--scratch-k 1] [--scratch-seeds 0] [--steps N] [--lr X]
          [--report-only]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from midas.bench import run_midas
from midas.commands import Call
from midas.envs.tasks import resolve_tasks


def ensure_demos(args, task: str, seed: int) -> tuple[Path, Call]:
    """The 5 demonstrations of (task, seed), shared by every K."""
    demos = Path(args.runs) / task / f"demos-s{seed}"
    call = Call("demos", task=task, num=max(args.ks), seed=seed, reset=args.reset, out=str(demos), overwrite=True,
                quiet=True)
    if not (demos / "meta" / "info.json").exists():
        run_midas(call, Path(args.runs) / task / f"demos-s{seed}.log")
    return demos, call


def cell_name(task: str, k: int | None, seed: int, kind: str) -> str:
    return f"{task}/{kind}-k{k}-s{seed}" if k else f"{task}/{kind}-s{seed}"


def result_path(args, task: str, k: int | None, seed: int, kind: str) -> Path:
    return Path(args.runs) / f"{cell_name(task, k, seed, kind)}.eval.json"


def cell(args, task: str, k: int | None, seed: int, kind: str) -> dict:
    """One (task, K, seed) entry; kind is 'bc', 'scratch' or 'zero-shot'."""
    runs = Path(args.runs)
    name = cell_name(task, k, seed, kind)
    result_file = result_path(args, task, k, seed, kind)
    log = runs / f"{name}.log"
    if result_file.exists():
        return json.loads(result_file.read_text())
    calls = []
    policy = None
    if kind != "zero-shot":
        demos, demo_call = ensure_demos(args, task, seed)
        calls.append(demo_call)
        out = runs / name
        call = Call("bc", task=task, demos=str(demos), num_demos=k, out=str(out), seed=seed, preset=args.preset,
                    quiet=True, from_scratch=kind == "scratch", steps=args.steps or None, lr=args.lr or None)
        if not (out / "policy" / "config.json").exists():
            run_midas(call, log)
        calls.append(call)
        policy = str(out)
    call = Call("eval", policy=policy, task=task, episodes=args.episodes, reset=args.reset, seed=1000 + seed,
                json=str(result_file), quiet=True)
    run_midas(call, log)
    calls.append(call)
    result = json.loads(result_file.read_text())
    result["commands"] = [c.command_line() for c in calls]
    result_file.write_text(json.dumps(result))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="ML45-test")
    parser.add_argument("--ks", default="1,3,5")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--reset", required=True)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument("--scratch-k", type=int, default=1, help="K of the from-scratch rows (0: none)")
    parser.add_argument("--scratch-seeds", default=None, help="seeds of the from-scratch rows (default: --seeds)")
    parser.add_argument("--report-only", action="store_true", help="aggregate the finished cells, run nothing")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--runs", default="runs/stage1", help="run folders (not committed)")
    parser.add_argument("--out", default="results/stage1")
    args = parser.parse_args()
    args.ks = [int(k) for k in args.ks.split(",")]
    tasks, seeds = resolve_tasks(args.tasks), [int(s) for s in args.seeds.split(",")]
    scratch_seeds = [int(s) for s in args.scratch_seeds.split(",")] if args.scratch_seeds else seeds
    jobs = [(t, None, s, "zero-shot") for t in tasks for s in seeds[:1]]
    for s in seeds:  # seed by seed, so that an interrupted table holds whole seeds
        jobs += [(t, k, s, "bc") for t in tasks for k in args.ks]
        jobs += [(t, args.scratch_k, s, "scratch") for t in tasks] if args.scratch_k and s in scratch_seeds else []
    started = time.time()
    if args.report_only:
        finished = [(job, json.loads(path.read_text())) for job in jobs if (path := result_path(args, *job)).exists()]
        print(f"{len(finished)} of {len(jobs)} cells finished")
        write_tables(args, tasks, seeds, finished, 0.0)
        return
    with ThreadPoolExecutor(args.workers) as pool:
        list(pool.map(lambda pair: ensure_demos(args, *pair), [(t, s) for s in seeds for t in tasks]))
        results = list(pool.map(lambda job: (job, cell(args, *job)), jobs))
    write_tables(args, tasks, seeds, results, time.time() - started)


def write_tables(args, tasks, seeds, results, seconds: float) -> None:
    table: dict[tuple, list[float]] = {}
    for (task, k, seed, kind), result in results:
        table.setdefault((task, kind, k), []).append(100 * result["success_rate"])
    columns = [("zero-shot", None, "zero-shot")] + [("bc", k, f"BC K={k}") for k in args.ks]
    columns += [("scratch", args.scratch_k, f"scratch K={args.scratch_k}")] if args.scratch_k else []
    def fmt(values: list[float], expected: int) -> str:
        text = f"{np.mean(values):.1f} ± {np.std(values):.1f}" if len(values) > 1 else f"{values[0]:.1f}"
        return text if len(values) == expected else f"{text} (n={len(values)})"

    n_scratch = len(args.scratch_seeds.split(",")) if args.scratch_seeds else len(seeds)
    lines = ["# Stage I: success (%) against the number of demonstrations K", "",
             f"`python {' '.join(sys.argv)}`", "",
             f"{time.strftime('%Y-%m-%d')}, {platform.machine()} ({os.cpu_count()} cores), {seconds / 60:.0f} min for the"
             f" missing cells; resets {args.reset}, {args.episodes} evaluation episodes per entry, mean ± std over seeds"
             f" {','.join(map(str, seeds))} (zero-shot: one evaluation seed; from scratch: seeds"
             f" {args.scratch_seeds or ','.join(map(str, seeds))}); '-' marks a cell not run.", "",
             "| task | " + " | ".join(c[2] for c in columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for task in tasks + ["average"]:
        cells = []
        for kind, k, _ in columns:
            if task == "average":
                means = [float(np.mean(table[(t, kind, k)])) for t in tasks if (t, kind, k) in table]
                cells.append(f"{np.mean(means):.1f}" if len(means) == len(tasks) else "-")
            else:
                expected = {"zero-shot": 1, "scratch": n_scratch}.get(kind, len(seeds))
                cells.append(fmt(table[(task, kind, k)], expected) if (task, kind, k) in table else "-")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text("\n".join(lines) + "\n")
    raw = [{"task": t, "k": k, "seed": s, "kind": kind, **{key: r[key] for key in
            ("success_rate", "ci95", "mean_length", "episodes", "reset", "seed", "commands") if key in r}}
           for (t, k, s, kind), r in results]
    (out / "results.json").write_text(json.dumps(raw, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
