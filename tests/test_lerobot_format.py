"""The midas reader on datasets it did not write: one written by LeRobot 0.4.4 itself, and one written by midas's
first writer (before the layout followed LeRobot's: tasks as a column, no meta/episodes/* indices, no quantiles).
No LeRobot is needed: the fixtures are committed (tests/fixtures/make_lerobot_fixture.py rewrites the first)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from midas.cli import main
from midas.data.episodes import UNKNOWN_SEED, read_episodes, read_info
from midas.errors import MidasError
from tests.fixtures.make_lerobot_fixture import ACTION_DIM, EPISODES, STATE_DIM, frame_values

FIXTURES = Path(__file__).parent / "fixtures"
LEROBOT = FIXTURES / "lerobot-v30-toy"
FIRST_WRITER = FIXTURES / "midas-v1-first-writer"


def test_reads_a_dataset_written_by_lerobot():
    assert "midas" not in read_info(LEROBOT)
    episodes = read_episodes(LEROBOT)
    assert [(ep.instruction, ep.length, ep.success) for ep in episodes] == EPISODES
    # Two recording sessions: episode 2 lies in the second data and episodes files.
    assert (LEROBOT / "data/chunk-000/file-001.parquet").exists()
    assert (LEROBOT / "meta/episodes/chunk-000/file-001.parquet").exists()
    for number, episode in enumerate(episodes):
        states, actions = zip(*(frame_values(number, t) for t in range(episode.length)))
        np.testing.assert_array_equal(episode.states[:-1], np.stack(states))
        np.testing.assert_array_equal(episode.states[-1], states[-1])  # no final state recorded: the last repeats
        np.testing.assert_array_equal(episode.actions, np.stack(actions))
        assert episode.states.shape == (episode.length + 1, STATE_DIM) and episode.actions.shape[1] == ACTION_DIM
        assert episode.successes.tolist() == [EPISODES[number][2] and t == episode.length - 1 for t in range(episode.length)]
        assert (episode.seed, episode.source, episode.reset, episode.config.size) == (UNKNOWN_SEED, "unknown", {}, 0)
    # The task: the Meta-World task whose instruction the episode's task string is, else the string itself.
    assert [ep.task for ep in episodes] == ["door-lock", "push the block", "door-lock"]


def test_inspect_a_lerobot_dataset(capsys):
    assert main(["inspect", str(LEROBOT)]) == 0
    out = capsys.readouterr().out
    assert "no midas block (a LeRobot dataset)" in out
    assert "3 episode(s), 12 frames" in out and "task 'door-lock' ('lock the door'), 5 steps, success=True" in out


def test_reads_a_dataset_of_midas_first_writer():
    episodes = read_episodes(FIRST_WRITER)
    assert [(ep.task, ep.instruction, ep.length, ep.success, ep.seed) for ep in episodes] == [
        ("door-lock", "lock the door", 3, True, 7), ("door-unlock", "unlock the door", 2, False, 8)]
    first = episodes[0]
    np.testing.assert_array_equal(first.states, (np.arange(4 * 39).reshape(4, 39) / 100 + 7).astype(np.float32))
    np.testing.assert_array_equal(first.actions, (np.arange(3 * 4).reshape(3, 4) / -50).astype(np.float32))
    assert first.reset == {"kind": "fixed", "variation": 0} and first.config.tolist() == [0.1, 0.2, 7.0]
    assert first.source == "scripted_expert"


@pytest.fixture
def lerobot_copy(tmp_path):
    return Path(shutil.copytree(LEROBOT, tmp_path / "ds"))


def replace_column(file: Path, name: str, values: list) -> None:
    table = pq.read_table(file)
    table = table.set_column(table.column_names.index(name), name, pa.array(values, type=table.schema.field(name).type))
    pq.write_table(table, file)


def test_data_path_is_honoured(lerobot_copy):
    info = json.loads((lerobot_copy / "meta/info.json").read_text())
    info["data_path"] = "frames/{chunk_index}-{file_index}.parquet"
    (lerobot_copy / "meta/info.json").write_text(json.dumps(info))
    (lerobot_copy / "frames").mkdir()
    for file_index in (0, 1):
        (lerobot_copy / f"data/chunk-000/file-00{file_index}.parquet").rename(lerobot_copy / f"frames/0-{file_index}.parquet")
    assert [ep.length for ep in read_episodes(lerobot_copy)] == [4, 3, 5]


def test_missing_second_data_file_is_named(lerobot_copy):
    (lerobot_copy / "data/chunk-000/file-001.parquet").unlink()
    with pytest.raises(MidasError, match=r"has no data/chunk-000/file-001.parquet: expected the data file"):
        read_episodes(lerobot_copy)


def test_bad_data_path(lerobot_copy):
    info = json.loads((lerobot_copy / "meta/info.json").read_text())
    info["data_path"] = "data/{episode}.parquet"
    (lerobot_copy / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(MidasError, match=r"has data_path 'data/\{episode\}.parquet': expected a pattern"):
        read_episodes(lerobot_copy)


def test_frames_of_another_task_are_refused(lerobot_copy):
    replace_column(lerobot_copy / "data/chunk-000/file-001.parquet", "task_index", [1] * 5)
    with pytest.raises(MidasError, match=r"frames of episode 2 have task_index 1 \('push the block'.*expected the"
                                         r" episode's task 'lock the door'"):
        read_episodes(lerobot_copy)


def test_episode_with_several_tasks_is_refused(lerobot_copy):
    replace_column(lerobot_copy / "meta/episodes/chunk-000/file-000.parquet", "tasks",
                   [["lock the door"], ["push the block", "lock the door"]])
    with pytest.raises(MidasError, match=r"episode 1 has tasks .*: expected one instruction string"):
        read_episodes(lerobot_copy)


def test_missing_state_feature(lerobot_copy):
    info = json.loads((lerobot_copy / "meta/info.json").read_text())
    info["features"]["observation.environment_state"] = info["features"].pop("observation.state")
    (lerobot_copy / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(MidasError, match=r"has no feature 'observation.state': expected the state and the action"):
        read_episodes(lerobot_copy)


def test_non_finite_state_names_the_file_and_episode(lerobot_copy):
    file = lerobot_copy / "data/chunk-000/file-001.parquet"
    states = pq.read_table(file).column("observation.state").to_pylist()
    states[2][1] = float("nan")
    replace_column(file, "observation.state", states)
    with pytest.raises(MidasError, match=r"file-001.parquet: episode 2: states or actions contain NaN"):
        read_episodes(lerobot_copy)
