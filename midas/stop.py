"""Stopping a long command on SIGINT or SIGTERM with a checkpoint, in bounded time.

Under :func:`on_signals` (``midas rl``, ``adapt``, ``bc``, ``pretrain``, ``filtered-bc``) the first SIGINT or SIGTERM
only sets a flag. The training loops look at it at their safe points (after a flow-matching step, a warmup step, a
chunk's updates, a collected episode, a step of an evaluation's environments): there the loop writes a checkpoint and
raises :class:`Interrupted`, which the CLI prints as one sentence naming the checkpoint and how to resume, with exit
status 128 + the signal's number (130 for SIGINT, 143 for SIGTERM). The state written at a safe point is one a resumed
run continues from to exactly the state of an uninterrupted one.

The time is bounded twice over: a safe point comes every few seconds, and should none come within ``GRACE_S`` seconds
of the signal (``MIDAS_STOP_GRACE_S``), or should a second signal come, the command is aborted at once with
:class:`Aborted` (a KeyboardInterrupt): every write is atomic, so the last checkpoint stays intact, and only the work
since it is lost. Outside ``on_signals`` (library use, tests) nothing changes: no flag is ever set.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

from midas.errors import MidasError

SIGNALS = (signal.SIGINT, signal.SIGTERM)
GRACE_S = float(os.environ.get("MIDAS_STOP_GRACE_S", "60"))

_requested: int | None = None  # the number of the signal that asked for a stop, while on_signals is active


class Interrupted(MidasError):
    """A stop asked for by a signal, reached at a safe point; ``checkpoint`` is the state written there (or None where
    the command had nothing to save since its last files, e.g. between tasks' demonstrations)."""

    def __init__(self, signum: int, checkpoint: str | Path | None = None):
        self.signum, self.checkpoint = signum, None if checkpoint is None else Path(checkpoint)
        super().__init__(self.describe())

    @property
    def exit_status(self) -> int:
        return 128 + self.signum

    def at(self, checkpoint: str | Path) -> Interrupted:
        """This stop, naming ``checkpoint`` if it names none yet (an outer loop knows where its state is)."""
        if self.checkpoint is None:
            self.checkpoint = Path(checkpoint)
            self.args = (self.describe(),)
        return self

    def describe(self, resume: str | None = None) -> str:
        where = (f"checkpoint at {str(self.checkpoint)!r}" if self.checkpoint is not None
                 else "the files already written are intact")
        hint = f"; resume with {resume}" if resume else ""
        return f"interrupted by {signal.Signals(self.signum).name}; {where}{hint}."


class Aborted(KeyboardInterrupt):
    """A second signal, or no safe point within the grace period: the command stops at once; the last checkpoint is
    intact (atomic writes), the work since it is lost."""

    def __init__(self, why: str):
        super().__init__(why)
        self.why = why


def requested() -> int | None:
    """The signal that asked for a stop (a number), or None."""
    return _requested


def check(checkpoint: str | Path | None = None) -> None:
    """A safe point with nothing to save: raise :class:`Interrupted` if a stop was asked for."""
    if _requested is not None:
        raise Interrupted(_requested, checkpoint)


def _handler(signum: int, frame) -> None:
    global _requested
    if _requested is not None:
        raise Aborted(f"a second {signal.Signals(signum).name} before the checkpoint was written")
    _requested = signum
    if GRACE_S > 0:
        signal.setitimer(signal.ITIMER_REAL, GRACE_S)


def _grace_over(signum: int, frame) -> None:
    raise Aborted(f"no safe point within {GRACE_S:g} s of the {signal.Signals(_requested or signal.SIGINT).name}")


@contextlib.contextmanager
def on_signals() -> Iterator[None]:
    """Turn SIGINT and SIGTERM into stop requests for the block (main thread only; elsewhere a no-op)."""
    global _requested
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _handler) for s in SIGNALS}
    previous[signal.SIGALRM] = signal.signal(signal.SIGALRM, _grace_over)
    _requested = None
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        for s, handler in previous.items():
            signal.signal(s, handler)
        _requested = None
