import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from midas.data.episodes import DATA_FILE, EPISODES_FILE, Episode, read_episodes, write_episodes
from midas.errors import MidasError


def make_episode(length=23, seed=0, success=True):
    rng = np.random.default_rng(seed)
    successes = np.zeros(length, bool)
    successes[-1] = success
    return Episode(task="door-lock", instruction="lock the door", states=rng.normal(size=(length + 1, 39)),
                   actions=rng.uniform(-1, 1, size=(length, 4)), successes=successes,
                   reset={"kind": "near", "radius": 0.02, "center": [0.1, 0.8, 0.15]},
                   config=rng.normal(size=3), seed=seed, source="scripted_expert")


def assert_same_episode(a, b):
    """Every field of two episodes is equal."""
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.successes, b.successes)
    np.testing.assert_array_equal(a.config, b.config)
    assert (a.task, a.instruction, a.reset, a.seed, a.source) == (b.task, b.instruction, b.reset, b.seed, b.source)


def test_round_trip_keeps_every_field(tmp_path):
    episodes = [make_episode(23, 0), make_episode(7, 1, success=False)]
    write_episodes(tmp_path / "ds", episodes)
    loaded = read_episodes(tmp_path / "ds")
    assert len(loaded) == 2
    for a, b in zip(episodes, loaded):
        assert_same_episode(a, b)
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_frames"] == 30 and info["total_episodes"] == 2
    rewards = pq.read_table(tmp_path / "ds" / DATA_FILE).column("next.reward").to_pylist()
    assert rewards[22] == 0.0 and rewards[:22] == [-1.0] * 22


@pytest.mark.parametrize("task, robot, fps, env", [("door-lock", "sawyer", 80, "metaworld-v3"),
                                                   ("libero-10-2", "panda", 20, "libero"),
                                                   ("not-a-task", "sawyer", 80, "metaworld-v3")])
def test_info_names_the_tasks_family(tmp_path, task, robot, fps, env):
    episode = make_episode(21)
    episode.task = task
    write_episodes(tmp_path / "ds", [episode])
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert (info["robot_type"], info["fps"], info["midas"]["env"]) == (robot, fps, env)
    timestamps = pq.read_table(tmp_path / "ds" / DATA_FILE).column("timestamp").to_pylist()
    assert timestamps[:2] == pytest.approx([0.0, 1.0 / fps]) and timestamps[-1] == pytest.approx(20 / fps)


def test_existing_output_is_kept_unless_overwrite(tmp_path):
    write_episodes(tmp_path / "ds", [make_episode(5)])
    with pytest.raises(MidasError, match="already exists"):
        write_episodes(tmp_path / "ds", [make_episode(9)])
    assert read_episodes(tmp_path / "ds")[0].length == 5
    write_episodes(tmp_path / "ds", [make_episode(9)], overwrite=True)
    assert read_episodes(tmp_path / "ds")[0].length == 9
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no temporary folders left behind


def test_failed_write_leaves_nothing(tmp_path):
    good, bad = make_episode(5), make_episode(5)
    bad.actions = np.zeros((5, 3), np.float32)  # another action size
    with pytest.raises(MidasError, match="action sizes"):
        write_episodes(tmp_path / "ds", [good, bad])
    assert list(tmp_path.iterdir()) == []


def test_episode_shape_errors():
    with pytest.raises(MidasError, match=r"expected \[T \+ 1, S\]"):
        Episode("door-lock", "lock the door", np.zeros((5, 39)), np.zeros((5, 4)), np.zeros(5, bool))
    with pytest.raises(MidasError, match="NaN"):
        Episode("door-lock", "lock the door", np.full((6, 39), np.nan), np.zeros((5, 4)), np.zeros(5, bool))


@pytest.fixture
def dataset(tmp_path):
    return write_episodes(tmp_path / "ds", [make_episode(11, 0), make_episode(6, 1)])


def test_missing_folder_and_files(tmp_path, dataset):
    with pytest.raises(MidasError, match="does not exist"):
        read_episodes(tmp_path / "nope")
    (dataset / DATA_FILE).unlink()
    with pytest.raises(MidasError, match="has no data/chunk-000"):
        read_episodes(dataset)


def test_malformed_info(dataset):
    (dataset / "meta/info.json").write_text("{not json")
    with pytest.raises(MidasError, match="not valid JSON"):
        read_episodes(dataset)


def test_wrong_version(dataset):
    info = json.loads((dataset / "meta/info.json").read_text())
    info["midas"]["format_version"] = 99
    (dataset / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(MidasError, match="format_version 99"):
        read_episodes(dataset)


def test_missing_column(dataset):
    table = pq.read_table(dataset / DATA_FILE).drop_columns(["action"])
    pq.write_table(table, dataset / DATA_FILE)
    with pytest.raises(MidasError, match=r"lacks the column\(s\) \['action'\]"):
        read_episodes(dataset)


def test_wrong_state_shape(dataset):
    table = pq.read_table(dataset / DATA_FILE)
    short = pa.array([row[:38] for row in table.column("observation.state").to_pylist()], type=pa.list_(pa.float32()))
    table = table.set_column(table.column_names.index("observation.state"), "observation.state", short)
    pq.write_table(table, dataset / DATA_FILE)
    with pytest.raises(MidasError, match="vectors of length 39"):
        read_episodes(dataset)


def test_inconsistent_frame_ranges(dataset):
    table = pq.read_table(dataset / EPISODES_FILE)
    lengths = table.column("length").to_pylist()
    lengths[0] += 1
    table = table.set_column(table.column_names.index("length"), "length", pa.array(lengths, type=pa.int64()))
    pq.write_table(table, dataset / EPISODES_FILE)
    with pytest.raises(MidasError, match="frame range"):
        read_episodes(dataset)


def test_info_that_is_not_an_object(dataset):
    (dataset / "meta/info.json").write_text("[]")
    with pytest.raises(MidasError, match="not a dataset description"):
        read_episodes(dataset)


def test_layout_is_lerobots(tmp_path):
    """What LeRobot 0.4.4 reads and appends to (tests/test_lerobot_parity.py checks it with LeRobot itself)."""
    episodes = [make_episode(11, 0), make_episode(6, 1), make_episode(4, 2)]
    episodes[1].instruction = "unlock the door"
    ds = write_episodes(tmp_path / "ds", episodes)
    tasks = pq.read_table(ds / "meta/tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    assert tasks.to_pylist() == [{"task_index": 0, "__index_level_0__": "lock the door"},
                                 {"task_index": 1, "__index_level_0__": "unlock the door"}]  # by first appearance
    info = json.loads((ds / "meta/info.json").read_text())
    assert (info["data_files_size_in_mb"], info["video_files_size_in_mb"], info["splits"]) == (100, 200, {"train": "0:3"})
    meta = pq.read_table(ds / EPISODES_FILE)
    assert meta.column("meta/episodes/chunk_index").to_pylist() == meta.column("meta/episodes/file_index").to_pylist() == [0] * 3
    stats = json.loads((ds / "meta/stats.json").read_text())
    keys = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    assert set(stats) == set(info["features"]) and all(set(s) == keys for s in stats.values())
    for name in info["features"]:
        assert {f"stats/{name}/{key}" for key in keys} <= set(meta.column_names)
    actions = np.concatenate([ep.actions for ep in episodes]).astype(np.float64)
    np.testing.assert_allclose(stats["action"]["q90"], np.sort(actions, axis=0)[int(np.ceil(0.9 * 21)) - 1])
    np.testing.assert_allclose(stats["action"]["mean"], actions.mean(0))
    assert stats["next.success"]["max"] == [True] and stats["task_index"]["max"] == [1] and stats["index"]["count"] == [21]
    np.testing.assert_allclose(meta.column("stats/action/max").to_pylist()[1], episodes[1].actions.max(0))


def test_reads_several_data_files(tmp_path):
    """Frames spread over data files as LeRobot spreads them (a second file after a dataset is reopened)."""
    episodes = [make_episode(11, 0), make_episode(6, 1)]
    ds = write_episodes(tmp_path / "ds", episodes)
    data = pq.read_table(ds / DATA_FILE)
    pq.write_table(data.slice(0, 11), ds / DATA_FILE)
    pq.write_table(data.slice(11), ds / "data/chunk-000/file-001.parquet")
    meta = pq.read_table(ds / EPISODES_FILE)
    meta = meta.set_column(meta.column_names.index("data/file_index"), "data/file_index", pa.array([0, 1], pa.int64()))
    pq.write_table(meta, ds / EPISODES_FILE)
    for a, b in zip(episodes, read_episodes(ds)):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)
