"""One command at a time per run folder (midas.locks), and the commands that hold the lock."""

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from midas.cli import main
from midas.errors import MidasError
from midas.locks import LOCK_FILE, contents, read_holder, run_lock
from tests.test_cli import TINY_ADAPT
from tests.test_inputs import refused, snapshot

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


def test_a_second_resume_is_refused_and_a_dead_holders_lock_taken_over(tmp_path, tiny_base, capsys):
    """The bug: two midas adapt --resume on one folder both ran; the second rewrote metrics.jsonl while the first
    kept writing to the deleted file."""
    out = tmp_path / "adapt"
    assert main(["adapt", "--task", "door-unlock", "--demos", "1", "--reset", "fixed", "--base", str(tiny_base),
                 "--out", str(out), "--quiet", *[a for s in TINY_ADAPT for a in ("--set", s)]]) == 0
    metrics = (out / "stage2" / "metrics.jsonl").read_bytes()
    first = hold_in_another_process(out)  # the first midas adapt --resume, still running
    try:
        refused(["adapt", "--resume", str(out), "--quiet"], capsys, out,
                f"is in use by midas adapt (PID {first.pid}, started ")
        assert (out / "stage2" / "metrics.jsonl").read_bytes() == metrics
    finally:
        first.kill()  # SIGKILL: no clean-up, the lock file stays behind with a dead PID
        first.wait()
    assert read_holder(out)["pid"] == first.pid
    assert main(["adapt", "--resume", str(out), "--quiet"]) == 0  # the stale lock is taken over
    assert not (out / LOCK_FILE).exists() and (out / "stage2" / "metrics.jsonl").read_bytes() == metrics


def test_a_lock_file_with_a_dead_pid_is_taken_over(tmp_path):
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / LOCK_FILE).write_text(json.dumps({"pid": int(done.stdout), "command": "midas rl"}))
    with run_lock(tmp_path, "rl"):
        assert read_holder(tmp_path)["pid"] == os.getpid()


@pytest.fixture
def held_runs(tmp_path, tiny_base, tiny_stage1, door_unlock_demos):
    """Run folders of each command, as a resume finds them (run.json), and the arguments that write them."""
    def run_folder(name, command, base):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "run.json").write_text(json.dumps({
            "run": command, "task": "door-unlock", "base": str(base), "demos": str(door_unlock_demos),
            "reset": "fixed", "preset": "cpu", "seed": 0, "set": TINY_ADAPT}))
        return folder

    (tmp_path / "runs").mkdir()
    bc = ["bc", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--base", str(tiny_base), "--steps", "1"]
    rl = ["rl", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--base", str(tiny_stage1),
          *[a for s in TINY_ADAPT for a in ("--set", s)]]
    return {
        "bc": (tmp_path / "bc", [*bc, "--out", str(tmp_path / "bc")]),
        "rl": (tmp_path / "rl", [*rl, "--out", str(tmp_path / "rl")]),
        "rl --resume": (run_folder("rl-run", "rl", tiny_stage1), ["rl", "--resume", str(tmp_path / "rl-run")]),
        "adapt --resume": (run_folder("adapt-run", "adapt", tiny_base), ["adapt", "--resume", str(tmp_path / "adapt-run")]),
        "filtered-bc --resume": (run_folder("fbc-run", "filtered-bc", tiny_stage1),
                                 ["filtered-bc", "--resume", str(tmp_path / "fbc-run")]),
        "pretrain": (tmp_path / "pretrain", ["pretrain", "--tasks", "door-unlock", "--demos-per-task", "1", "--steps",
                                             "1", "--eval-episodes", "1", "--out", str(tmp_path / "pretrain")]),
        "bench": (tmp_path / "results", ["bench", "--tasks", "door-unlock", "--methods", "zero-shot", "--seeds", "1",
                                         "--out", str(tmp_path / "results"), "--runs", str(tmp_path / "runs")]),
        "eval --json into a run": (run_folder("bc-run", "bc", tiny_base),
                                   ["eval", "--policy", str(tiny_base), "--task", "door-unlock", "--episodes", "1",
                                    "--max-steps", "5", "--json", str(tmp_path / "bc-run" / "eval.json")]),
    }


@pytest.mark.parametrize("case", ["bc", "rl", "rl --resume", "adapt --resume", "filtered-bc --resume", "pretrain",
                                  "bench", "eval --json into a run"])
def test_every_command_that_writes_a_run_folder_refuses_one_in_use(case, held_runs, tmp_path, capsys):
    folder, argv = held_runs[case]
    with run_lock(folder, "test"):
        refused([*argv, "--quiet"], capsys, tmp_path, f"is in use by midas test (PID {os.getpid()}, started ")
    assert not (folder / LOCK_FILE).exists()


def test_eval_json_outside_a_run_folder_takes_no_lock(tmp_path, tiny_base, capsys):
    with run_lock(tmp_path, "test"):  # a folder that holds no run (no run.json, no policy/): nothing to protect
        assert main(["eval", "--policy", str(tiny_base), "--task", "door-unlock", "--episodes", "1", "--max-steps", "5",
                     "--json", str(tmp_path / "eval.json"), "--quiet"]) == 0
    assert json.loads((tmp_path / "eval.json").read_text())["episodes"] == 1
