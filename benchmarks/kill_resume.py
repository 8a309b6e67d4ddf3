"""kill -9 a tiny ``midas rl`` run at random points, resume it each time, and compare it with an uninterrupted run.

Run:  python benchmarks/kill_resume.py --kills 20 [--signal KILL|TERM|INT] [--seed 0] [--out results/faults]

One uninterrupted run (the reference) and one run killed ``--kills`` times, both of door-unlock with the same seed on a
tiny base policy and one scripted demonstration, at a tiny Stage II size (``SETS``). Each kill point is drawn at
random: a line count of the reference's metrics.jsonl (0 = while the command starts up) and a delay after this
invocation's log reaches it, so kills land in every phase (demo warmup, collection, warmup, online episodes and their
updates, curve and final evaluations) and at any moment of one, checkpoint writes included. After each kill the run is
resumed (``midas rl --resume``; started again as new if it was killed before its run.json existed), and after the last
one it runs to its end. Then the two are compared: every metrics.jsonl row (without the wall-clock ``wall_s``),
final_eval.json (successes and lengths), the actor in policy/ and the checkpoint's counters, all exactly.
With ``--signal TERM`` (or INT) the run is stopped gracefully instead (midas.stop): it must exit with 128 + the signal
and one sentence naming its checkpoint.

Writes kill_resume_<signal>.md (the table, the command, date and machine) and .json into ``--out``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's midas, as the runs' PYTHONPATH
TASK = "door-unlock"
SETS = ["env.max_episode_steps=50", "replay.batch_size=8", "stage2.bottleneck_dim=8", "stage2.hidden=[32,32,32]",
        "stage2.num_critics=2", "stage2.candidates=4", "stage2.elites=2", "stage2.parl_steps=2",
        "stage2.critic_updates_per_step=1", "stage2.actor_updates_per_step=1", "stage2.warmup_env_steps=10",
        "stage2.warmup_steps=4", "stage2.warmup_updates=1", "stage2.online_env_steps=100", "stage2.eval_every=25",
        "stage2.eval_episodes=2", "stage2.curve_eval_episodes=2", "stage2.checkpoint_every=10",
        "stage2.fresh_base_samples=false", "stage2.demo_warmup_passes=1"]
TIMING = ("wall_s",)  # the only fields that may differ between the runs


def midas(*args: str) -> list[str]:
    return [sys.executable, "-m", "midas.cli", *args]


def environment() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))


def make_inputs(work: Path) -> tuple[Path, Path]:
    """A tiny untrained generalist (as tests/conftest.py's tiny_base) and one scripted demonstration."""
    from midas.envs.tasks import TASKS
    from midas.policies import GeneralistConfig, GeneralistPolicy

    import torch

    torch.manual_seed(0)
    base = work / "base"
    policy = GeneralistPolicy(GeneralistConfig(width=32, backbone_layers=2, heads=2, ffn_width=64, head_width=64,
                                               head_layers=1))
    policy.encoder([TASKS[TASK].instruction])
    policy.save(base)
    demos = work / "demos"
    subprocess.run(midas("demos", "--task", TASK, "--num", "1", "--reset", "fixed", "--out", str(demos), "--quiet"),
                   check=True, env=environment(), stdout=subprocess.DEVNULL)
    return base, demos


def lines(path: Path) -> int:
    try:
        return len(path.read_text().splitlines())
    except FileNotFoundError:
        return 0


def counters(run: Path) -> dict | None:
    try:
        return json.loads((run / "state" / "state.json").read_text())["counters"]
    except (FileNotFoundError, ValueError, KeyError):
        return None


def where(c: dict | None) -> str:
    if c is None:
        return "none"
    if c["phase"] == "collect" and c["env_steps"] == 0:
        return f"demo warmup step {c['demo_warmup_step']}"
    return {"collect": f"collect, {c['env_steps']} chunks", "warmup": f"warmup step {c['warmup_step']}",
            "online": f"online, {c['online_env_steps']} chunks", "done": "done"}[c["phase"]]


def metrics_rows(run: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING}
            for line in (run / "metrics.jsonl").read_text().splitlines()]


def compare(a: Path, b: Path) -> dict[str, bool]:
    finals = [json.loads((r / "final_eval.json").read_text()) for r in (a, b)]
    actor = [hashlib.sha256((r / "policy" / "actor.safetensors").read_bytes()).hexdigest() for r in (a, b)]
    state = [{k: v for k, v in counters(r).items() if k != "wall_seconds"} for r in (a, b)]
    return {"metrics.jsonl rows (without wall_s)": metrics_rows(a) == metrics_rows(b),
            "final_eval.json successes and lengths": all(
                finals[0][k] == finals[1][k] for k in ("successes", "lengths", "success_rate")),
            "policy/actor.safetensors (SHA-256)": actor[0] == actor[1],
            "checkpoint counters (without wall_seconds)": state[0] == state[1]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--signal", default="KILL", choices=["KILL", "TERM", "INT"])
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill points (the runs use --seed 0)")
    parser.add_argument("--max-delay", type=float, default=0.5, help="the most seconds a kill waits after its line")
    parser.add_argument("--out", default=None, help="write the table and JSON here (default: print only)")
    parser.add_argument("--work", default=None, help="folder of the runs (default: a temporary one)")
    args = parser.parse_args()
    signum = getattr(signal, f"SIG{args.signal}")
    rng = np.random.default_rng(args.seed)
    work = Path(args.work or tempfile.mkdtemp(prefix="kill-resume-"))
    work.mkdir(parents=True, exist_ok=True)
    started = time.time()
    base, demos = make_inputs(work)
    new = lambda out: midas("rl", "--task", TASK, "--demos", str(demos), "--base", str(base), "--reset", "fixed",  # noqa: E731
                            "--seed", "0", "--out", str(out), "--quiet", *[a for s in SETS for a in ("--set", s)])

    t0 = time.monotonic()
    subprocess.run(new(work / "full"), check=True, env=environment(), stdout=subprocess.DEVNULL)
    full_s = time.monotonic() - t0
    total = lines(work / "full" / "metrics.jsonl")
    print(f"uninterrupted run: {full_s:.1f} s, {total} metrics rows", flush=True)

    run, log = work / "killed", []
    targets = sorted(rng.integers(0, total + 1, size=args.kills).tolist())
    t_all = time.monotonic()
    for i, target in enumerate(targets + [None]):  # the last invocation runs to the end
        command = midas("rl", "--resume", str(run), "--quiet") if (run / "run.json").exists() else new(run)
        before = counters(run)
        launch_ns = time.time_ns()
        child = subprocess.Popen(command, env=environment(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                 text=True)
        if target is None:
            _, err = child.communicate()
            log.append({"kill": "end", "resumed_from": where(before), "rc": child.returncode, "stderr": err.strip()})
            break
        metrics = run / "metrics.jsonl"
        while child.poll() is None:  # this invocation's log (rewritten at its resume) has reached the target line
            fresh = metrics.exists() and metrics.stat().st_mtime_ns >= launch_ns
            if target == 0 or (fresh and lines(metrics) >= target):
                break
            time.sleep(0.005)
        delay = float(rng.uniform(0, args.max_delay))
        time.sleep(delay)
        alive = child.poll() is None
        if alive:
            child.send_signal(signum)
        at = (time.time_ns() - launch_ns) / 1e9
        _, err = child.communicate()
        exit_s = (time.time_ns() - launch_ns) / 1e9 - at  # from the signal to the process's end
        log.append({"kill": i + 1, "target_line": target, "delay_s": round(delay, 3), "at_s": round(at, 2),
                    "exit_after_s": round(exit_s, 2),
                    "killed": alive, "rc": child.returncode, "lines_at_kill": lines(metrics),
                    "resumed_from": where(before), "checkpoint_after": where(counters(run)),
                    "stderr": err.strip().splitlines()[-1] if err.strip() else ""})
        print(log[-1], flush=True)
    killed_s = time.monotonic() - t_all
    checks = compare(work / "full", run)
    graceful_ok = all(e["rc"] == 128 + signum and "checkpoint at" in e["stderr"] for e in log
                      if e["kill"] != "end" and e["killed"] and signum != signal.SIGKILL)
    ok = all(checks.values()) and log[-1]["rc"] == 0 and graceful_ok

    table = ["| kill | target row | delay s | signal at s | exited s later | rc | rows at kill | resumed from |"
             " checkpoint after |", "|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for e in log[:-1]:
        table.append(f"| {e['kill']} | {e['target_line']} | {e['delay_s']:.2f} | {e['at_s']:.2f}"
                     f"{'' if e['killed'] else ' (had ended)'} | {e['exit_after_s']:.2f} | {e['rc']} | {e['lines_at_kill']} | {e['resumed_from']}"
                     f" | {e['checkpoint_after']} |")
    table.append(f"| end | | | | | {log[-1]['rc']} | | {log[-1]['resumed_from']} | done |")
    kills_done = sum(e.get("killed", False) for e in log)
    report = [f"# kill -{args.signal} and resume: a tiny midas rl run", "",
              f"- command: `python benchmarks/kill_resume.py --kills {args.kills} --signal {args.signal} --seed"
              f" {args.seed}`",
              f"- date: {time.strftime('%Y-%m-%d %H:%M %z')}; machine: {platform.node()}, {platform.machine()},"
              f" {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}, Python {platform.python_version()},"
              f" OMP_NUM_THREADS={environment()['OMP_NUM_THREADS']}, niceness {os.nice(0)}",
              f"- run: `midas rl --task {TASK} --reset fixed --seed 0` on a tiny untrained generalist and one scripted"
              f" demonstration, `--set` {' '.join(SETS)}",
              f"- uninterrupted run: {full_s:.1f} s, {total} metrics rows; the killed run: {kills_done} signals"
              f" delivered of {args.kills} drawn, {len(log)} invocations, {killed_s:.1f} s in all"
              f" ({killed_s / len(log):.1f} s per invocation); whole benchmark {time.time() - started:.0f} s", "",
              *table, "", "| compared with the uninterrupted run | equal |", "|---|---|",
              *[f"| {name} | {'yes' if same else '**no**'} |" for name, same in checks.items()], "",
              f"result: {'PASS' if ok else 'FAIL'}"]
    print("\n".join(report))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        name = f"kill_resume_{args.signal.lower()}"
        (out / f"{name}.md").write_text("\n".join(report) + "\n")
        (out / f"{name}.json").write_text(json.dumps({"args": vars(args), "uninterrupted_s": full_s, "rows": total,
                                                      "invocations": log, "checks": checks, "pass": ok,
                                                      "killed_run_s": killed_s}, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
