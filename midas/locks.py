"""One command at a time per run folder: ``run_lock`` holds ``FOLDER/.midas.lock`` for the life of a command.

Two commands writing one run folder corrupt it: a second ``midas adapt --resume`` cut metrics.jsonl back to its
checkpoint while the first kept appending to the file it had open, which no longer existed. Every command that writes
a run folder takes ``fcntl.flock`` on a lock file inside it, so a second one fails at once, with the PID the holder
wrote into the file. The kernel releases the lock when the holder's process ends, however it ends, so a lock file left
by a killed command is stale by construction and is taken over by the next command. The file is removed when the
command ends, and a folder the lock had to create is removed again if the command wrote nothing into it.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from midas.errors import MidasError
from midas.io import ensure_writable_dir

LOCK_FILE = ".midas.lock"
HOLDER_WAIT_S = 2.0  # a holder writes its PID just after it takes the lock: how long a refused command waits to read it


def contents(folder: Path) -> list[str]:
    """The names in ``folder`` other than its lock file (empty if the folder does not exist)."""
    folder = Path(folder)
    return sorted(p.name for p in folder.iterdir() if p.name != LOCK_FILE) if folder.is_dir() else []


def is_run_folder(folder: Path) -> bool:
    """Whether ``folder`` is a run folder of a midas command (it records its arguments or holds a policy)."""
    return (Path(folder) / "run.json").exists() or (Path(folder) / "policy" / "config.json").exists()


def read_holder(folder: Path) -> dict[str, Any] | None:
    """The command that holds (or, if stale, last held) the lock of ``folder``: pid, command, started; or None."""
    try:
        holder = json.loads((Path(folder) / LOCK_FILE).read_text() or "null")
    except (OSError, ValueError):
        return None
    return holder if isinstance(holder, dict) and isinstance(holder.get("pid"), int) else None


@contextlib.contextmanager
def run_lock(folder: str | Path, command: str, wait: bool = False) -> Iterator[Path]:
    """Hold the lock of ``folder`` (created if needed) while the block runs; ``command`` names the holder (``rl``).

    Another holder is refused with a MidasError naming its PID, or with ``wait`` waited for (midas bench's shared
    per-(task, seed) folders). A lock left by a process that died is taken over.
    """
    folder = Path(folder)
    created = _missing(folder)  # the folders this lock makes, deepest first: removed again if they stay empty
    fd = None
    try:
        ensure_writable_dir(folder)
        fd = _acquire(folder, command, wait)
        yield folder
    finally:
        if fd is not None:
            _release(folder, fd)
        for path in created:
            try:
                path.rmdir()
            except OSError:  # not empty (the command wrote there), or gone
                break


def _missing(folder: Path) -> list[Path]:
    missing, path = [], folder.absolute()
    while not path.exists() and path != path.parent:
        missing.append(path)
        path = path.parent
    return missing


def _same_file(fd: int, path: Path) -> bool:
    try:
        on_disk = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(fd)
    return (on_disk.st_dev, on_disk.st_ino) == (held.st_dev, held.st_ino)


def _acquire(folder: Path, command: str, wait: bool) -> int:
    path = folder / LOCK_FILE
    while True:
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(fd)
            raise MidasError(_in_use_message(folder)) from None
        except OSError as error:
            os.close(fd)
            raise MidasError(f"Cannot lock run folder {str(folder)!r} ({error.strerror}): expected a file system"
                             " that supports flock.") from None
        if _same_file(fd, path):
            break
        os.close(fd)  # the previous holder removed the file after this one opened it: lock the new file
    holder = {"pid": os.getpid(), "command": f"midas {command}", "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(holder) + "\n").encode(), 0)
    return fd


def _in_use_message(folder: Path) -> str:
    deadline = time.monotonic() + HOLDER_WAIT_S
    while (holder := read_holder(folder)) is None and time.monotonic() < deadline:
        time.sleep(0.02)
    who = (f"{holder.get('command', 'another midas command')} (PID {holder['pid']}, started {holder.get('started')})"
           if holder else "another midas command (PID unknown)")
    return (f"Run folder {str(folder)!r} is in use by {who}: expected one midas command at a time on a run folder;"
            " wait for it to end, or stop it.")


def _release(folder: Path, fd: int) -> None:
    try:
        if _same_file(fd, folder / LOCK_FILE):
            (folder / LOCK_FILE).unlink()
    finally:
        os.close(fd)
