"""Success of the LIBERO scripted demonstrators on each task's 50 canonical init states.

Run (with the libero extra):  python benchmarks/libero_demos.py --out results/libero
(LIBERO-Long, into OUT/demos.md), and for the pretraining suites:
python benchmarks/libero_demos.py --tasks LIBERO-Object,LIBERO-Spatial --table pretrain_demos.md --out results/libero
Each episode resets to init state i (fixtures placed with seed i) and runs the task's script closed-loop through the
chunked env's primitive steps, 500 at most, ending at LIBERO's check_success: what ``collect_demonstrations`` sees
before it discards failures. Episodes are appended to ``OUT/demos/<task>.jsonl`` as they finish, so a second run
continues where one stopped; ``OUT/<table>`` (the rows: every task of the suites asked for) is rewritten after every
task. ``--save-demos DIR`` also writes each
task's successful episodes as a dataset (``DIR/<task>``, the format ``midas demos`` writes).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from midas.config import EnvConfig
from midas.envs.experts import make_expert, run_expert_episode
from midas.envs.libero_experts import SCRIPTS
from midas.envs.libero_tasks import LIBERO_10, NUM_INIT_STATES, SPLITS, TASKS, parse_reset
from midas.envs.registry import make_env, resolve_tasks
from midas.io import atomic_write_text


def target(task: str) -> float:
    """Issue 19: every LIBERO-10 task >= 90 % on its init states, the pretraining tasks >= 80 % each."""
    return 0.9 if task in LIBERO_10 else 0.8


def parse_range(spec: str) -> list[int]:
    first, _, last = spec.partition("-")
    return list(range(int(first), int(last or first) + 1))


def run_task(task: str, init_states: list[int], log: Path, save_demos: Path | None) -> list[dict]:
    done = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    todo = [i for i in init_states if i not in {r["init_state"] for r in done}]
    if not todo and not save_demos:
        return done
    env = make_env(task, "full", EnvConfig(family="libero"), seed=0)
    expert = make_expert(env)
    episodes = []
    for i in todo if not save_demos else init_states:
        env.reset_distribution = parse_reset(f"fixed:{i}")
        wall, cpu = time.perf_counter(), time.process_time()
        episode = run_expert_episode(env, expert, seed=i)
        record = {"task": task, "init_state": i, "success": episode.success, "steps": episode.length,
                  "cpu_s": round(time.process_time() - cpu, 2), "wall_s": round(time.perf_counter() - wall, 2)}
        if i in todo:
            with log.open("a") as f:
                f.write(json.dumps(record) + "\n")
            done.append(record)
            print(json.dumps(record), flush=True)
        if episode.success:
            episodes.append(episode)
    env.close()
    if save_demos and episodes:
        from midas.data.episodes import write_episodes

        write_episodes(save_demos / task, episodes, overwrite=True,
                       extra_info={"collection": {"task": task, "script": SCRIPTS[task].__name__,
                                                  "init_states": init_states}})
    return done


def ranges(indices) -> str:
    """``0-9, 12`` for the init states 0 to 9 and 12."""
    spans: list[list[int]] = []
    for i in sorted(set(indices)):
        if spans and i == spans[-1][1] + 1:
            spans[-1][1] = i
        else:
            spans.append([i, i])
    return ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in spans)


def table(results: dict[str, list[dict]], rows: list[str], command: str, init_states: list[int]) -> str:
    suites = [name for name, tasks in SPLITS.items() if set(tasks) & set(rows)]
    lines = [
        f"# LIBERO scripted demonstrators ({', '.join(suites)}): success on the canonical init states",
        "",
        f"Command: `{command}`  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores shared with other jobs"
        f" (load {os.getloadavg()[0]:.1f} at the"
        f" end), Python {platform.python_version()}; date {time.strftime('%Y-%m-%d')}.  ",
        f"Init states: this run asked for {init_states[0]}-{init_states[-1]} of each task's {NUM_INIT_STATES} (LIBERO's"
        " .pruned_init); a row counts every episode recorded for its task (the 'init states' column, from"
        " demos/<task>.jsonl), fixtures placed with the init state's index as seed; success = LIBERO's"
        " check_success within 500 primitive steps (the episode ends there). Steps: mean over successes. CPU s: mean"
        " process time per episode (the wall-clock here depended on other jobs). Target: >= 90 % for a LIBERO-10"
        " task, >= 80 % for a pretraining task (issue 19).",
        "",
        "| task | instruction | script | init states | success | % | on target | mean steps | CPU s / episode |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for task in rows:
        words = TASKS[task].instruction
        records = results.get(task, [])
        if task not in SCRIPTS:
            lines.append(f"| {task} | {words} | none yet | - | - | - | no | - | - |")
            continue
        if not records:
            lines.append(f"| {task} | {words} | {SCRIPTS[task].__name__} | - | not run | - | - | - | - |")
            continue
        wins = [r for r in records if r["success"]]
        rate = len(wins) / len(records)
        steps = sum(r["steps"] for r in wins) / len(wins) if wins else float("nan")
        cpu = sum(r["cpu_s"] for r in records) / len(records)
        lines.append(f"| {task} | {words} | {SCRIPTS[task].__name__} | {ranges(r['init_state'] for r in records)}"
                     f" | {len(wins)}/{len(records)} | {100 * rate:.0f}"
                     f" | {'yes' if rate >= target(task) else 'no'} | {steps:.0f} | {cpu:.1f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="LIBERO-10", help="a LIBERO suite (LIBERO-10, LIBERO-Object,"
                        " LIBERO-Spatial) or comma-separated tasks and suites")
    parser.add_argument("--init-states", default=f"0-{NUM_INIT_STATES - 1}")
    parser.add_argument("--out", default="results/libero")
    parser.add_argument("--table", default="demos.md", help="the table's file name in --out")
    parser.add_argument("--save-demos", default=None, help="also write each task's successes as a dataset here")
    args = parser.parse_args()
    out, init_states = Path(args.out), parse_range(args.init_states)
    tasks = [task for part in args.tasks.split(",") for task in resolve_tasks(part)]
    rows = [task for suite in SPLITS.values() if set(suite) & set(tasks) for task in suite]
    (out / "demos").mkdir(parents=True, exist_ok=True)
    command = (f"python benchmarks/libero_demos.py --tasks {args.tasks} --init-states {args.init_states}"
               f" --out {args.out} --table {args.table}")
    results = {}
    for task in rows:
        log = out / "demos" / f"{task}.jsonl"
        if task in tasks and task in SCRIPTS:
            results[task] = run_task(task, init_states, log, Path(args.save_demos) if args.save_demos else None)
        elif log.exists():
            results[task] = [json.loads(line) for line in log.read_text().splitlines()]
        atomic_write_text(out / args.table, table(results, rows, command, init_states))
    print((out / args.table).read_text())


if __name__ == "__main__":
    main()
