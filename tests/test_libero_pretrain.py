"""midas pretrain for LIBERO: splits and held-out tasks, one family per run (always), and, with the libero extra, a
tiny pretraining end to end (scripted demos from the init states, training, evaluation on a held-out LIBERO-10 task)."""

import json

import pytest

from midas.cli import main
from midas.envs import registry
from midas.envs.libero_tasks import LIBERO_10, LIBERO_90_LONG_SCENES, LIBERO_OBJECT, LIBERO_SPATIAL, TASKS
from midas.envs.tasks import SPLITS
from midas.policies.generalist.pretrain import held_out_tasks
from tests.test_libero_env import needs_libero


def test_libero_pretraining_splits_hold_out_libero_10():
    assert registry.resolve_tasks("LIBERO-Object,LIBERO-Spatial") == [*LIBERO_OBJECT, *LIBERO_SPATIAL]
    mixed = registry.resolve_tasks("libero-object-1, LIBERO-Object")  # each task once, in the order given
    assert len(mixed) == 10 and mixed[:3] == ["libero-object-1", "libero-object-0", "libero-object-2"]
    assert held_out_tasks("LIBERO-Object,LIBERO-Spatial", [*LIBERO_OBJECT, *LIBERO_SPATIAL]) == list(LIBERO_10)
    assert held_out_tasks("LIBERO-Spatial", list(LIBERO_SPATIAL)) == list(LIBERO_10)
    assert held_out_tasks("ML45-train", list(SPLITS["ML45-train"])) == list(SPLITS["ML45-test"])  # as before
    assert held_out_tasks("libero-object-0,libero-object-1", ["libero-object-0", "libero-object-1"]) == []
    assert registry.tasks_family(list(LIBERO_OBJECT)).name == "libero"
    assert held_out_tasks("LIBERO-90-Long-scenes", list(LIBERO_90_LONG_SCENES)) == list(LIBERO_10)
    assert registry.get_family("libero").tasks == (*LIBERO_10, *LIBERO_OBJECT, *LIBERO_SPATIAL, *LIBERO_90_LONG_SCENES)


@pytest.mark.parametrize("argv", [["--tasks", "door-lock,libero-object-0"],
                                  ["--tasks", "LIBERO-Object", "--zero-shot-tasks", "door-lock"]])
def test_pretraining_on_two_families_is_one_sentence_and_writes_nothing(tmp_path, capsys, argv):
    assert main(["pretrain", *argv, "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "The tasks mix environment families (" in err and "expected tasks of one family" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


@needs_libero
def test_libero_pretraining_end_to_end(tmp_path, capsys, monkeypatch):
    from midas.data.episodes import read_episodes
    from midas.envs.libero_env import STATE_PARTS
    from midas.policies.generalist.model import GeneralistPolicy

    out = tmp_path / "pretrain"
    assert main(["pretrain", "--tasks", "libero-object-0", "--zero-shot-tasks", "libero-10-0", "--demos-per-task",
                 "1", "--steps", "4", "--batch-size", "4", "--eval-episodes", "1", "--out", str(out), "--quiet"]) == 0
    demos = read_episodes(out / "demos" / "libero-object-0")
    assert len(demos) == 1 and demos[0].success and demos[0].reset == {"kind": "full"}
    assert demos[0].states.shape[1] == 114 and demos[0].actions.shape[1] == 7
    meta = json.loads((out / "policy" / "config.json").read_text())
    assert (meta["config"]["state_dim"], meta["config"]["action_dim"]) == (114, 7)
    assert [tuple(part) for part in meta["config"]["state_tokens"]] == list(STATE_PARTS)
    assert set(meta["instructions"]) == {task.instruction for task in TASKS.values()}  # LIBERO's, not Meta-World's
    report = json.loads((out / "report.json").read_text())
    assert {t: r["kind"] for t, r in report["per_task"].items()} == {"libero-object-0": "train",
                                                                     "libero-10-0": "zero-shot"}
    assert json.loads((out / "run.json").read_text())["family"] == "libero"
    policy = GeneralistPolicy.load(out / "policy")
    assert policy.encoder._model is None  # LIBERO-10's instructions came with the checkpoint
    capsys.readouterr()
    # the pretrained LIBERO generalist is a policy for LIBERO tasks
    assert main(["eval", "--policy", str(out), "--task", "libero-10-1", "--episodes", "1", "--max-steps", "20",
                 "--num-envs", "1", "--json", str(tmp_path / "eval.json"), "--quiet"]) == 0
    assert json.loads((tmp_path / "eval.json").read_text())["episodes"] == 1
    # shipped as midas/policies/checkpoints/generalist-libero/ (here: standing in for it), it is LIBERO's default
    from midas.policies import folders

    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, "libero", out / "policy")
    assert main(["eval", "--task", "libero-10-1", "--episodes", "1", "--max-steps", "20", "--num-envs", "1",
                 "--json", str(tmp_path / "default.json"), "--quiet"]) == 0
    given, shipped = (json.loads((tmp_path / name).read_text()) for name in ("eval.json", "default.json"))
    assert shipped["policy"] == "default:libero" and given["policy"] == str(out)
    assert (shipped["successes"], shipped["lengths"]) == (given["successes"], given["lengths"])  # the same policy
