"""Where a result came from: the code's git commit, the command, the times and the machine's load.

Captured by the command that makes the result (a table built later can know neither the commit the code was at nor
how busy the machine was), and written into the JSON it already writes: ``capture`` when it starts, ``finish`` when
its result is written. Nothing here may fail a run: a fact that cannot be read is None.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from midas.io import atomic_write_json

SOURCE = Path(__file__).resolve().parent  # the midas package folder whose commit is recorded


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(SOURCE), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):  # no git, or it hangs
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_state() -> dict[str, Any]:
    """The commit of the source checkout and whether its tracked files under midas/ differ from it; None for both
    when the package is not a checkout of this project (an installed wheel: no pyproject.toml beside it)."""
    if not (SOURCE.parent / "pyproject.toml").exists():
        return {"git_commit": None, "git_dirty": None}
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no", "--", ".") if commit else None
    return {"git_commit": commit, "git_dirty": None if status is None else status != ""}


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]  # 1, 5 and 15 minute averages of runnable processes
    except OSError:
        return None


@functools.cache
def cpu_has_fast_bf16() -> bool:
    """Whether this CPU runs bfloat16 matmuls in hardware (AVX-512 BF16 or AMX), which ``precision="auto"`` uses.
    Without them oneDNN emulates bfloat16: on a 2-core AVX2 EPYC a critic update at batch 64 took 1.59 s in bf16
    against 0.10 s in fp32 (results/stage2/update_cost_fast.md)."""
    import torch

    try:
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except AttributeError:  # a torch without these probes: assume none
        return False


def capture(argv: list[str] | None = None) -> dict[str, Any]:
    """The provenance of a command starting now; ``argv`` are its arguments after ``midas`` (default: sys.argv)."""
    import torch

    command = shlex.join(["midas", *argv]) if argv is not None else shlex.join(sys.argv)
    return {"command": command, **git_state(), "started": _now(), "finished": None,
            "load_avg": {"start": _load(), "end": None},
            "machine": {"arch": platform.machine(), "cpu_count": os.cpu_count(),
                        "torch_threads": torch.get_num_threads(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
                        "cpu_bf16": cpu_has_fast_bf16()},  # what precision="auto" resolves to (bf16 if true)
            "python": platform.python_version(), "torch": torch.__version__}


def capture_script() -> dict[str, Any]:
    """:func:`capture` for a script under benchmarks/: its command named by the script's file name, without this
    checkout's path."""
    return capture() | {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])}


def finish(block: dict[str, Any] | None) -> dict[str, Any]:
    """A copy of ``block`` closed now: the finish time and the load at the end. Without a block (a caller that
    captured none at its start) a new one is made, started now."""
    block = block if block is not None else capture()
    return block | {"finished": _now(), "load_avg": {**block["load_avg"], "end": _load()}}


def record_resume(config_path: Path, block: dict[str, Any]) -> None:
    """Add ``block`` to the ``resumed`` list of a run folder's config.json: a resumed run may span commits and loads."""
    if config_path.exists():
        saved = json.loads(config_path.read_text())
        atomic_write_json(config_path, saved | {"resumed": [*saved.get("resumed", []), block]})
