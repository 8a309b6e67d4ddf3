"""Atomic file and folder writes: a reader never sees a half-written file, and a failed write loses nothing."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from midas.errors import MidasError


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _make_readable(folder: Path) -> None:
    """mkdtemp makes 0700 and safetensors writes 0600: give a finished folder the modes of any new file or folder."""
    umask = _umask()
    os.chmod(folder, 0o777 & ~umask)
    for root, dirs, files in os.walk(folder):
        for name in dirs:
            os.chmod(os.path.join(root, name), 0o777 & ~umask)
        for name in files:
            os.chmod(os.path.join(root, name), 0o666 & ~umask)


def ensure_writable_dir(path: Path) -> None:
    """Create ``path`` (and parents) if needed and check that files can be written there."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-"):
            pass
    except OSError as error:
        raise MidasError(f"Cannot write to folder {str(path)!r} ({error.strerror}): expected a writable location.") from None


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and an atomic rename."""
    path = Path(path)
    ensure_writable_dir(path.parent)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.tmp-")
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a result file should be as readable as any new file
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def keep_lines(path: Path, count: int) -> None:
    """Cut a log file (metrics.jsonl) back to its first ``count`` lines, the ones a checkpoint counted: what an
    interrupted run logged after its last checkpoint is logged again when it resumes."""
    path = Path(path)
    if path.exists():
        lines = path.read_text().splitlines()[:count]
        atomic_write_text(path, "".join(line + "\n" for line in lines))


def recover_directory(path: Path) -> None:
    """Undo what a kill (SIGKILL, power loss) left of an :func:`atomic_directory` of ``path``: if it struck between
    moving the previous folder aside and moving the new one in, ``path`` is missing and the previous folder waits in
    ``.NAME.old-*/NAME``: it is put back. Leftover temporary and old folders are removed. Call it only while holding
    the run folder's lock (no other writer)."""
    path = Path(path)
    if not path.parent.is_dir():
        return
    olds = sorted(path.parent.glob(f".{path.name}.old-*"), key=lambda p: p.stat().st_mtime)
    if not path.exists():
        kept = [old / path.name for old in olds if (old / path.name).is_dir()]
        if kept:
            os.replace(kept[-1], path)
    for leftover in [*olds, *path.parent.glob(f".{path.name}.tmp-*")]:
        shutil.rmtree(leftover, ignore_errors=True) if leftover.is_dir() else leftover.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_directory(path: Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary folder that replaces ``path`` only when the block finishes without an exception.

    An existing ``path`` is an error unless ``overwrite``; then it is swapped out only after the new folder is complete.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise MidasError(f"Output folder {str(path)!r} already exists: expected a new path (or pass --overwrite).")
    ensure_writable_dir(path.parent)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.tmp-"))
    try:
        yield tmp
        _make_readable(tmp)
        if path.exists():
            old = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.old-"))
            os.replace(path, old / path.name)
            try:
                os.replace(tmp, path)
            except BaseException:
                os.replace(old / path.name, path)  # put the previous version back
                shutil.rmtree(old, ignore_errors=True)
                raise
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
