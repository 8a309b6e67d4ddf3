"""Inputs are checked against what they claim before a command writes anything (midas.inputs)."""

import json

import pytest

from midas.cli import main
from midas.data.episodes import write_episodes
from midas.inputs import demos_fingerprint, policy_fingerprint
from tests.conftest import relabel
from tests.test_cli import TINY_ADAPT

TINY_SETS = [a for s in TINY_ADAPT for a in ("--set", s)]


def snapshot(root):
    """Every path under ``root``, with each file's size and modification time: what a refused command must not
    change."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) if p.is_file() else "dir"
            for p in sorted(root.rglob("*"))}


def refused(argv, capsys, root, message):
    """Run ``midas ARGV``: it must exit 2 with one line holding ``message`` and leave ``root`` as it was."""
    before = snapshot(root)
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert snapshot(root) == before
    return err


@pytest.fixture
def other_task_demos(door_unlock_demo, tmp_path):
    """Demonstrations that say they show door-lock."""
    folder = tmp_path / "door-lock-demos"
    write_episodes(folder, [relabel(door_unlock_demo, "door-lock")])
    return folder


@pytest.mark.parametrize("command", ["bc", "rl", "adapt", "filtered-bc"])
def test_demos_of_another_task_are_refused_before_anything_is_written(command, other_task_demos, tiny_base,
                                                                      tiny_stage1, tmp_path, capsys):
    base = tiny_stage1 if command in ("rl", "filtered-bc") else tiny_base
    argv = [command, "--task", "door-unlock", "--demos", str(other_task_demos), "--base", str(base),
            "--out", str(tmp_path / "run"), "--quiet"] + (TINY_SETS if command != "bc" else [])
    refused(argv, capsys, tmp_path, "holds demonstrations of ['door-lock']: expected only 'door-unlock'")
    assert not (tmp_path / "run").exists()  # midas adapt: no Stage I started, no folder made


def test_unsuccessful_demos_are_refused_before_anything_is_written(door_unlock_demo, tiny_stage1, tmp_path, capsys):
    import dataclasses

    failed = dataclasses.replace(door_unlock_demo, successes=door_unlock_demo.successes & False)
    write_episodes(tmp_path / "demos", [failed])
    refused(["rl", "--task", "door-unlock", "--demos", str(tmp_path / "demos"), "--base", str(tiny_stage1),
             "--out", str(tmp_path / "run"), "--quiet", *TINY_SETS], capsys, tmp_path,
            "holds 1 unsuccessful demonstration(s)")


@pytest.mark.parametrize("command", ["rl", "filtered-bc"])
def test_a_stage1_base_of_another_task_is_refused(command, door_unlock_demo, tiny_stage1, tmp_path, capsys):
    write_episodes(tmp_path / "hand-insert-demos", [relabel(door_unlock_demo, "hand-insert")])
    refused([command, "--task", "hand-insert", "--base", str(tiny_stage1), "--demos", str(tmp_path / "hand-insert-demos"),
             "--out", str(tmp_path / "run"), "--quiet", *TINY_SETS], capsys, tmp_path,
            f"--base {str(tiny_stage1)!r} is a Stage I policy of ['door-unlock'] (its config.json): expected one cloned"
            " on 'hand-insert', the --task.")


@pytest.mark.parametrize("command, base, message", [
    ("adapt", "stage1", "expected a generalist checkpoint"),  # adapt and bc clone a generalist, not pi_base^K
    ("bc", "stage1", "expected a generalist checkpoint"),
    ("filtered-bc", "generalist", "expected a Stage I policy"),  # filtered BC continues pi_base^K
])
def test_a_base_of_the_wrong_kind_is_refused(command, base, message, door_unlock_demos, tiny_base, tiny_stage1,
                                              tmp_path, capsys):
    base = tiny_stage1 if base == "stage1" else tiny_base
    refused([command, "--task", "door-unlock", "--base", str(base), "--demos", str(door_unlock_demos),
             "--out", str(tmp_path / "run"), "--quiet"], capsys, tmp_path, message)


def test_a_bad_stage2_option_is_refused_before_stage1(door_unlock_demos, tiny_base, tmp_path, capsys):
    refused(["adapt", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--base", str(tiny_base),
             "--out", str(tmp_path / "run"), "--set", "stage2.distillation=nope", "--quiet"], capsys, tmp_path,
            "stage2.distillation is 'nope'")


def test_bc_run_again_with_other_inputs_is_refused(door_unlock_demo, tiny_base, tmp_path, capsys):
    three = tmp_path / "three"
    write_episodes(three, [relabel(door_unlock_demo, "door-unlock", shift=0.001 * i) for i in range(3)])
    other = tmp_path / "other"
    write_episodes(other, [relabel(door_unlock_demo, "door-unlock", shift=0.01)])
    lock_demos = tmp_path / "door-lock"
    write_episodes(lock_demos, [relabel(door_unlock_demo, "door-lock")])
    out = tmp_path / "bc"
    first = ["bc", "--task", "door-unlock", "--demos", str(three), "--num-demos", "1", "--base", str(tiny_base),
             "--steps", "2", "--out", str(out), "--quiet"]
    assert main(first) == 0
    record = json.loads((out / "run.json").read_text())
    assert record["run"] == "bc" and record["num_demos"] == 1 and record["demos_sha256"]
    differ = "holds Stage I of other inputs: "
    k3 = [*first[:6], "3", *first[7:]]
    refused(k3, capsys, tmp_path, differ + "demonstrations (K = 1 there, 3 given)")
    refused(["bc", "--task", "door-unlock", "--demos", str(other), *first[5:]], capsys, tmp_path,
            differ + "demonstrations (other episodes than the K = 1 there)")
    refused(["bc", "--task", "door-lock", "--demos", str(lock_demos), *first[5:]], capsys, tmp_path,
            differ + "--task ('door-unlock' there, 'door-lock' given)")
    refused([*first, "--lr", "1e-2"], capsys, tmp_path, differ + "training settings (--preset, --steps, --lr or --set)")
    err = refused([*first, "--seed", "1"], capsys, tmp_path, "expected a new --out, or the same inputs to continue it.")
    assert "--seed (0 there, 1 given)" in err
    # a folder from before bc kept run.json is compared with its policy's config.json
    (out / "run.json").unlink()
    refused(k3, capsys, tmp_path, differ + "demonstrations (K = 1 there, 3 given)")
    assert main(first) == 0  # the same inputs continue the (finished) run
    assert json.loads((out / "run.json").read_text()) == record


def test_a_folder_of_another_command_is_not_continued_as_another(door_unlock_demos, tiny_base, tmp_path, capsys):
    out = tmp_path / "bc"
    assert main(["bc", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--base", str(tiny_base),
                 "--steps", "1", "--out", str(out), "--quiet"]) == 0
    refused(["rl", "--resume", str(out), "--quiet"], capsys, tmp_path,
            f"{str(out)!r} is a run folder of midas bc: expected one of midas rl.")
    (tmp_path / "rl").mkdir()
    (tmp_path / "rl" / "run.json").write_text(json.dumps({"run": "rl", "task": "door-unlock"}))
    refused(["bc", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--out", str(tmp_path / "rl"), "--quiet"],
            capsys, tmp_path, "holds a run of another midas command (its run.json)")


@pytest.mark.parametrize("changed", ["demos", "base"])
def test_a_resume_from_other_inputs_is_refused(changed, door_unlock_demo, door_unlock_demos, tiny_base, tiny_stage1,
                                               tmp_path, capsys):
    write_episodes(tmp_path / "demos", [door_unlock_demo])
    run = tmp_path / "rl"
    run.mkdir()
    inputs = {"demos_sha256": demos_fingerprint([door_unlock_demo]), "base_sha256": policy_fingerprint(tiny_stage1)}
    (run / "run.json").write_text(json.dumps({
        "run": "rl", "task": "door-unlock", "base": str(tiny_stage1), "demos": str(tmp_path / "demos"),
        "reset": "fixed", "preset": "cpu", "seed": 0, "set": TINY_ADAPT, "inputs": inputs}))
    if changed == "demos":  # the dataset at the recorded path was replaced by another
        write_episodes(tmp_path / "demos", [relabel(door_unlock_demo, "door-unlock", shift=0.01)], overwrite=True)
        message = "the demonstrations in --demos differ from those the run was started with"
    else:  # the recorded base is another policy now (the same task)
        saved = json.loads((run / "run.json").read_text())
        (run / "run.json").write_text(json.dumps(saved | {"base": str(tiny_base)}))
        message = "the weights of --base differ from those the run was started with"
    refused(["rl", "--resume", str(run), "--quiet"], capsys, tmp_path, message)
