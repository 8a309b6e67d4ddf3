"""Summarise Stage II run folders side by side: curve evaluations, final success, online successes, and the health
signals of the critics and the actor (TD target range, PA-RL's target gap to the base chunk, the actor's std).

Run:  python benchmarks/stage2_run_summary.py RUN_DIR [RUN_DIR ...] [--out results/.../summary.md]
Each RUN_DIR is a ``midas rl`` run folder (metrics.jsonl, final_eval.json when finished).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def summarise(run_dir: Path) -> dict:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line]
    online = [r for r in rows if r["phase"] == "online"]
    evals = [r for r in rows if r["phase"] == "eval"]
    final = run_dir / "final_eval.json"

    def values(key: str) -> list[float]:
        return [r[key] for r in online if key in r]

    td = values("td_target")
    return {
        "run": str(run_dir),
        "curve": [(r["online_env_steps"], round(100 * r["success_rate"])) for r in evals],
        "final": round(100 * json.loads(final.read_text())["success_rate"]) if final.exists() else None,
        "online_episodes": len(online),
        "online_successes": sum(bool(r["success"]) for r in online),
        "online_chunks": online[-1]["online_env_steps"] if online else 0,
        "td_target_range": (round(min(td), 1), round(max(td), 1)) if td else None,
        "target_base_gap": round(float(np.mean(values("target_base_gap"))), 3) if values("target_base_gap") else None,
        "actor_std": round(float(np.mean(values("actor_std"))), 4) if values("actor_std") else None,
        "wall_min": round(rows[-1]["wall_s"] / 60, 1) if rows else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    lines = ["| run | curve evaluations (online chunks: success %) | final % (50 ep.) | online successes |"
             " TD target min / max | mean PA-RL target gap | mean actor std | wall min |", "|---|---|---|---|---|---|---|---|"]
    for run in args.runs:
        s = summarise(run)
        curve = ", ".join(f"{x}: {y}" for x, y in s["curve"])
        td = "-" if s["td_target_range"] is None else f"{s['td_target_range'][0]} / {s['td_target_range'][1]}"
        lines.append(f"| {s['run']} | {curve} | {s['final'] if s['final'] is not None else '-'} |"
                     f" {s['online_successes']} of {s['online_episodes']} ({s['online_chunks']} chunks) | {td} |"
                     f" {s['target_base_gap']} | {s['actor_std']} | {s['wall_min']} |")
    text = "\n".join(lines) + "\n"
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
