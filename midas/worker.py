"""``python -m midas.worker CALL_JSON``: run one midas command given as a :class:`midas.commands.Call`.

``midas bench`` runs each step of its grid in a process of its own (one thread each, so two share the 2 cores, and
each can fail or be killed alone) and hands it the step as a typed call rather than a command line to parse. The
command runs as ``midas.cli.run`` runs a parsed command line: the same messages and exit statuses, and the call's
equivalent command line as its provenance.

Started by the bench (``MIDAS_PARENT_PID`` set), the worker dies with the process that started it: a run left running
after its bench, or after the Ray worker that ran its step, would hold its run folder's lock and keep writing while a
retry of the step resumed the same folder; killed with its parent, it leaves its last checkpoint to the retry.
"""

from __future__ import annotations

import os
import signal
import sys

from midas.backends import PARENT_PID_ENV
from midas.cli import run
from midas.commands import Call

PR_SET_PDEATHSIG = 1  # prctl(2): the signal this process gets when its parent dies


def die_with_parent() -> None:
    """Linux: have the kernel SIGKILL this process when its parent dies (and exit now if it already has)."""
    parent = os.environ.pop(PARENT_PID_ENV, None)  # popped: the command's own children are not the bench's
    if parent is None or not sys.platform.startswith("linux"):
        return
    import ctypes

    ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != int(parent):  # the parent died before prctl took effect
        sys.exit(137)


def main(argv: list[str]) -> int:
    die_with_parent()
    if len(argv) != 1:
        print("usage: python -m midas.worker CALL_JSON (a midas.commands.Call, as midas bench writes it)",
              file=sys.stderr)
        return 2
    call = Call.from_json(argv[0])
    return run(call.args(), call.argv())


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
