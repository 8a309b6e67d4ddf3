import pytest
from metaworld.env_dict import ML10_V3, ML45_V3, MT50_V3

from midas.envs.tasks import SPLITS, TASKS, get_task, resolve_tasks
from midas.errors import MidasError


def test_fifty_tasks_each_with_instruction_and_two_distinct_paraphrases():
    assert len(TASKS) == 50
    for spec in TASKS.values():
        phrases = {spec.instruction, *spec.paraphrases}
        assert len(spec.paraphrases) >= 2 and len(phrases) == 1 + len(spec.paraphrases), spec.name


def test_splits_match_metaworld():
    strip = lambda names: sorted(n[: -len("-v3")] for n in names)  # noqa: E731
    assert sorted(SPLITS["MT50"]) == strip(MT50_V3)
    assert sorted(SPLITS["ML45-train"]) == strip(ML45_V3["train"])
    assert sorted(SPLITS["ML45-test"]) == strip(ML45_V3["test"])
    assert sorted(SPLITS["ML10-train"]) == strip(ML10_V3["train"])
    assert sorted(SPLITS["ML10-test"]) == strip(ML10_V3["test"])


def test_task_names_with_or_without_version_suffix():
    assert get_task("door-lock-v3").name == "door-lock"
    assert resolve_tasks("door-lock, box-close") == ["door-lock", "box-close"]
    assert resolve_tasks("ML45-test") == list(SPLITS["ML45-test"])


def test_unknown_task_suggests_close_names():
    with pytest.raises(MidasError, match="Did you mean 'door-lock'"):
        get_task("door-lok")
