"""Run a midas command (or a benchmark script) with the LIBERO state's object slots in another order.

Diagnostic of the layout's slot binding. midas's LIBERO state fills its object slots with the BDDL's objects of
interest first (midas.envs.libero_env), so in every pretraining task of the shipped generalist slot 0 is the object to
move and slot 1 its target, while a two-object LIBERO-Long task puts its second object in slot 1 and the target in
slot 2 (libero-10-1: cream cheese, butter, basket). ``--first 0,2`` moves those slots to the front (cream cheese,
basket, butter, then the rest in their order), so the first sub-task is laid out as the generalist's pretraining was.
Every environment the command builds in this process uses the order: collect the demonstrations, train Stage I and
evaluate through this wrapper alike. The shipped generalist itself is unchanged.

The run records name this wrapper: their ``command`` starts with ``libero_slot_order.py --first ...`` and they carry
``libero_slot_order`` (the slot indices of the default layout, front first).

Run:  python benchmarks/libero_slot_order.py --first 0,2 demos --task libero-10-1 --num 1 --seed 0 --out D
      python benchmarks/libero_slot_order.py --first 0,2 bc --task libero-10-1 --demos D --out S --seed 0
      python benchmarks/libero_slot_order.py --first 0,2 eval --task libero-10-1 --policy S --episodes 50 --seed 1000
      python benchmarks/libero_slot_order.py --first 0,2 benchmarks/libero_subgoals.py --task libero-10-1 --policy S
"""

from __future__ import annotations

import argparse
import runpy
import shlex
import sys
from pathlib import Path

import numpy as np

from midas.errors import MidasError


def parse_first(text: str) -> list[int]:
    try:
        first = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise MidasError(f"--first is {text!r}: expected comma-separated slot indices such as 0,2.") from None
    if not first or len(set(first)) != len(first) or min(first) < 0:
        raise MidasError(f"--first is {text!r}: expected distinct slot indices >= 0 such as 0,2.")
    return first


def use_slot_order(first: list[int]) -> None:
    """Make every ChunkedLiberoEnv built from now on put the default layout's slots ``first`` in front."""
    from midas.envs.libero_env import ChunkedLiberoEnv

    index_scene = ChunkedLiberoEnv._index_scene

    def reordered(self) -> None:
        index_scene(self)
        filled = len(self._body_ids)
        if max(first) >= filled:
            raise MidasError(f"--first names slot {max(first)} but {self.task.name} fills slots 0-{filled - 1}.")
        order = first + [k for k in range(filled) if k not in first]
        self._body_ids = self._body_ids[np.array(order)]
        names = [self.layout[f"object_{k}"] for k in order]
        self.layout = {**{f"object_{k}": name for k, name in enumerate(names)},
                       "articulation": self.layout["articulation"]}

    ChunkedLiberoEnv._index_scene = reordered


def record_wrapper(first: list[int], wrapper_argv: list[str]) -> None:
    """Provenance blocks from now on name this wrapper's command line and the slot order."""
    import midas.provenance as provenance

    capture = provenance.capture
    command = shlex.join([Path(sys.argv[0]).name, *wrapper_argv])
    provenance.capture = lambda argv=None: capture(argv) | {"command": command, "libero_slot_order": first}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     usage="%(prog)s --first I,J,... (MIDAS-COMMAND ... | SCRIPT.py ...)")
    parser.add_argument("--first", required=True, help="slot indices of the default layout to put first, e.g. 0,2")
    args, rest = parser.parse_known_args()
    try:
        first = parse_first(args.first)
        if not rest:
            raise MidasError("Nothing to run: expected a midas command (demos, bc, eval, ...) or a script.py after"
                             " --first.")
        use_slot_order(first)
        record_wrapper(first, sys.argv[1:])
    except MidasError as error:
        raise SystemExit(f"libero_slot_order: {error}") from None
    if rest[0].endswith(".py"):  # a benchmark script, run as its own __main__ with its own arguments
        sys.argv = [rest[0], *rest[1:]]
        runpy.run_path(rest[0], run_name="__main__")
        return
    from midas.cli import main as midas_main

    sys.exit(midas_main(rest))


if __name__ == "__main__":
    main()
