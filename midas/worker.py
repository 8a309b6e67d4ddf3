"""``python -m midas.worker CALL_JSON``: run one midas command given as a :class:`midas.commands.Call`.

``midas bench`` runs each step of its grid in a process of its own (one thread each, so two share the 2 cores, and
each can fail or be killed alone) and hands it the step as a typed call rather than a command line to parse. The
command runs as ``midas.cli.run`` runs a parsed command line: the same messages and exit statuses, and the call's
equivalent command line as its provenance.
"""

from __future__ import annotations

import sys

from midas.cli import run
from midas.commands import Call


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m midas.worker CALL_JSON (a midas.commands.Call, as midas bench writes it)",
              file=sys.stderr)
        return 2
    call = Call.from_json(argv[0])
    return run(call.args(), call.argv())


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
