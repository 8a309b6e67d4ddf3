"""What the resumable runs share (the Stage II loop, Filtered BC, flow training): the metrics log, the wall-clock
summed over invocations, and the learning curve.

A run appends one JSON line per row to ``metrics.jsonl`` (:class:`MetricsLog`) and commits, with each checkpoint,
how many lines it had logged by then; a resumed run cuts the log back to that count, so that its log equals an
uninterrupted run's. :class:`RunLog` is that log with the run's counters at the head of every row and its
wall-clock (``wall_s``): seconds of work summed over invocations, where the time lost after a checkpoint to an
interruption is not counted and the work redone after resuming is.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from midas.io import atomic_write_text, keep_lines


class MetricsLog:
    """A run's ``metrics.jsonl``: one JSON object per line, appended and flushed row by row."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def append(self, row: dict[str, Any]) -> None:
        with self.path.open("a") as log:
            log.write(json.dumps(row) + "\n")

    def count(self) -> int:
        """Lines logged so far (what a checkpoint records)."""
        return len(self.path.read_text().splitlines()) if self.path.exists() else 0

    def cut(self, lines: int) -> None:
        """Keep the first ``lines`` lines (a checkpoint's count; 0 empties the log of a run that starts over)."""
        keep_lines(self.path, lines)

    def keep(self, predicate: Callable[[dict[str, Any]], bool]) -> None:
        """Keep the rows for which ``predicate`` holds (a state that counts its rows rather than its lines)."""
        if self.path.exists():
            lines = [line for line in self.path.read_text().splitlines() if line and predicate(json.loads(line))]
            atomic_write_text(self.path, "".join(line + "\n" for line in lines))

    def rows(self) -> list[dict[str, Any]]:
        return [json.loads(line) for line in self.path.read_text().splitlines() if line] if self.path.exists() else []


class RunLog:
    """The metrics log and wall-clock of a resumable run: rows start with ``context()`` (the run's counters) and
    ``wall_s``; :meth:`commit` gives what the run's checkpoint stores, :meth:`cut` and :meth:`start_clock` what a
    resume restores."""

    def __init__(self, run_dir: str | Path, context: Callable[[], dict[str, Any]]):
        self.metrics = MetricsLog(Path(run_dir) / "metrics.jsonl")
        self.context = context
        self.start_clock()

    def cut(self, lines: int) -> None:
        """Drop what was logged after the checkpoint that counted ``lines`` (0: the run starts over)."""
        self.metrics.cut(lines)

    def start_clock(self, saved_seconds: float = 0.0) -> None:
        """The wall-clock counts from now, on top of the ``saved_seconds`` of the checkpoint resumed from."""
        self._saved, self._since = saved_seconds, time.monotonic()

    def seconds(self) -> float:
        """Wall-clock seconds of the run so far, over all its invocations."""
        return self._saved + time.monotonic() - self._since

    def log(self, row: dict[str, Any]) -> None:
        self.metrics.append({**self.context(), "wall_s": round(self.seconds(), 1), **row})

    def commit(self) -> dict[str, Any]:
        """``wall_seconds`` (the clock goes on from it) and ``metrics_lines``, for the checkpoint being written."""
        self.start_clock(self.seconds())
        return {"wall_seconds": self._saved, "metrics_lines": self.metrics.count()}


def plot_learning_curve(run_dir: str | Path, title: str) -> None:
    """``learning_curve.png``: the success rate of the run's curve evaluations (rows of phase "eval") and their 95 %
    intervals against primitive environment steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    evals = [r for r in MetricsLog(run_dir / "metrics.jsonl").rows() if r.get("phase") == "eval"]
    if not evals:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    x = [r["primitive_steps"] for r in evals]
    ax.plot(x, [100 * r["success_rate"] for r in evals], marker="o")
    ax.fill_between(x, [100 * r["ci95"][0] for r in evals], [100 * r["ci95"][1] for r in evals], alpha=0.2)
    ax.set_xlabel("environment steps (primitive, all phases)")
    ax.set_ylabel("success %")
    ax.set_ylim(-2, 102)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    tmp = run_dir / ".learning_curve.tmp.png"
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(run_dir / "learning_curve.png")
