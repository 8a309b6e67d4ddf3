"""What the resumable runs share (the Stage II loop, Filtered BC, flow training): the metrics log, the wall-clock
summed over invocations, and the learning curve.

A run appends one JSON line per row to ``metrics.jsonl`` (:class:`MetricsLog`) and commits, with each checkpoint,
how many lines it had logged by then; a resumed run cuts the log back to that count, so that its log equals an
uninterrupted run's. :class:`RunLog` is that log with the run's counters at the head of every row and its
wall-clock (``wall_s``): seconds of work summed over invocations, where the time lost after a checkpoint to an
interruption is not counted and the work redone after resuming is.

With ``tensorboard=True`` the log also writes the numbers of each row as TensorBoard scalars into ``tensorboard/``
beside it (:class:`TensorBoardMirror`), for ``tensorboard --logdir``; metrics.jsonl stays the record.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any

from midas.errors import MidasError
from midas.io import atomic_write_text, keep_lines

TENSORBOARD_EXTRA = "pip install 'midas-rl[tensorboard]'"


def check_tensorboard() -> None:
    """Refuse ``--tensorboard`` in one sentence, before anything is written, where the extra is not installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401  (needs the tensorboard package)
    except ImportError:
        raise MidasError(f"--tensorboard needs the tensorboard package: expected it installed ({TENSORBOARD_EXTRA}),"
                         " or no --tensorboard.") from None


class TensorBoardMirror:
    """The numbers of a metrics log's rows as TensorBoard scalars in ``folder``, one tag per phase and key
    (``online/critic_loss``, ``eval/success_rate``; ``train/loss`` for rows without a phase).

    A row's x is its phase's own counter where it has one (``warmup_step``: the warmup runs at a fixed env step),
    else its ``x`` key. Event files cannot be cut back, so when the log is (a resume), the folder is written again
    from the rows kept: it always shows what metrics.jsonl holds.
    """

    def __init__(self, folder: Path, x: str, skip: Collection[str] = ()):
        self.folder, self.x, self.skip = Path(folder), x, {x, *skip}
        self.writer = None

    def rebuild(self, rows: list[dict[str, Any]]) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.close()
        shutil.rmtree(self.folder, ignore_errors=True)
        self.writer = SummaryWriter(str(self.folder))
        for row in rows:
            self._add(row)
        self.writer.flush()

    def add(self, row: dict[str, Any]) -> None:
        self._add(row)
        self.writer.flush()  # rows come per episode or per hundred steps: cheap, and a killed run loses none

    def _add(self, row: dict[str, Any]) -> None:
        phase = row.get("phase", "train")
        counter = f"{phase.replace('-', '_')}_step"
        step = row.get(counter, row.get(self.x, 0))
        for key, value in row.items():
            if key not in self.skip and key != counter and isinstance(value, (int, float)):
                self.writer.add_scalar(f"{phase}/{key}", float(value), int(step))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


class MetricsLog:
    """A run's ``metrics.jsonl``: one JSON object per line, appended and flushed row by row.

    ``tensorboard``: also mirror the rows' numbers into ``tensorboard/`` beside the file (x from the rows' ``x`` key,
    the keys in ``skip`` left out), rebuilt from the file when the log is opened and whenever it is cut back.
    """

    def __init__(self, path: str | Path, tensorboard: bool = False, x: str = "step", skip: Collection[str] = ()):
        self.path = Path(path)
        self.mirror = TensorBoardMirror(self.path.parent / "tensorboard", x, skip) if tensorboard else None
        if self.mirror is not None:
            self.mirror.rebuild(self.rows())

    def append(self, row: dict[str, Any]) -> None:
        with self.path.open("a") as log:
            log.write(json.dumps(row) + "\n")
        if self.mirror is not None:
            self.mirror.add(row)

    def _rebuild_mirror(self) -> None:
        if self.mirror is not None:
            self.mirror.rebuild(self.rows())

    def count(self) -> int:
        """Lines logged so far (what a checkpoint records)."""
        return len(self.path.read_text().splitlines()) if self.path.exists() else 0

    def cut(self, lines: int) -> None:
        """Keep the first ``lines`` lines (a checkpoint's count; 0 empties the log of a run that starts over)."""
        keep_lines(self.path, lines)
        self._rebuild_mirror()

    def replace(self, lines: list[str]) -> None:
        """Rewrite the log as ``lines``, the part of it that the caller keeps (a trainer resumed at a saved step)."""
        atomic_write_text(self.path, "".join(line + "\n" for line in lines))
        self._rebuild_mirror()

    def keep(self, predicate: Callable[[dict[str, Any]], bool]) -> None:
        """Keep the rows for which ``predicate`` holds (a state that counts its rows rather than its lines)."""
        if self.path.exists():
            lines = [line for line in self.path.read_text().splitlines() if line and predicate(json.loads(line))]
            atomic_write_text(self.path, "".join(line + "\n" for line in lines))
        self._rebuild_mirror()

    def rows(self) -> list[dict[str, Any]]:
        return [json.loads(line) for line in self.path.read_text().splitlines() if line] if self.path.exists() else []


class RunLog:
    """The metrics log and wall-clock of a resumable run: rows start with ``context()`` (the run's counters) and
    ``wall_s``; :meth:`commit` gives what the run's checkpoint stores, :meth:`cut` and :meth:`start_clock` what a
    resume restores. With ``tensorboard`` the rows' own numbers (not the counters) are TensorBoard scalars against
    ``env_steps``."""

    def __init__(self, run_dir: str | Path, context: Callable[[], dict[str, Any]], tensorboard: bool = False):
        self.metrics = MetricsLog(Path(run_dir) / "metrics.jsonl", tensorboard, x="env_steps",
                                  skip=[*context(), "wall_s"])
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
