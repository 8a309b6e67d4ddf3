"""One command at a time per run folder (midas.locks)."""

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from midas.errors import MidasError
from midas.locks import LOCK_FILE, contents, read_holder, run_lock

ROOT = Path(__file__).resolve().parents[1]
HOLD = ("import sys\nfrom midas.locks import run_lock\nwith run_lock(sys.argv[1], sys.argv[2]):\n"
        "    print('locked', flush=True)\n    sys.stdin.readline()\n")


def hold_in_another_process(folder, command="adapt"):
    """A process holding the lock of ``folder`` until its stdin gets a line (or it is killed)."""
    child = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), command], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert child.stdout.readline() == "locked\n"
    return child


def test_the_lock_is_exclusive_names_its_holder_and_leaves_nothing(tmp_path):
    folder = tmp_path / "new" / "run"
    with run_lock(folder, "rl"):
        assert read_holder(folder)["pid"] == os.getpid() and read_holder(folder)["command"] == "midas rl"
        assert contents(folder) == []  # the lock file is not the run's content
        with pytest.raises(MidasError, match=rf"'{folder}' is in use by midas rl \(PID {os.getpid()}, started "):
            with run_lock(folder, "bc"):
                pass
    assert not (tmp_path / "new").exists()  # made by the lock, written nothing: removed again
    with run_lock(folder, "rl"):
        (folder / "metrics.jsonl").write_text("{}\n")
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.jsonl"]  # the run stays, the lock file goes


def test_a_failed_command_leaves_no_folder_it_made(tmp_path):
    with pytest.raises(MidasError, match="bad input"):
        with run_lock(tmp_path / "a" / "b", "rl"):
            raise MidasError("bad input")
    assert list(tmp_path.iterdir()) == []


def test_a_waiting_lock_gets_the_folder_when_the_holder_ends(tmp_path):
    child = hold_in_another_process(tmp_path / "cell", "bench")
    got, errors = [], []

    def wait_for_it():
        try:
            with run_lock(tmp_path / "cell", "bench", wait=True):
                got.append(read_holder(tmp_path / "cell")["pid"])
        except Exception as error:  # noqa: BLE001 - reported below
            errors.append(error)

    waiter = threading.Thread(target=wait_for_it)
    waiter.start()
    assert waiter.is_alive() and not got  # the child holds the lock: the waiter cannot have it yet
    child.communicate("\n")
    waiter.join(60)
    assert not errors and got == [os.getpid()]


def test_a_lock_file_with_a_dead_pid_is_taken_over(tmp_path):
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / LOCK_FILE).write_text(json.dumps({"pid": int(done.stdout), "command": "midas rl"}))
    with run_lock(tmp_path, "rl"):
        assert read_holder(tmp_path)["pid"] == os.getpid()
