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


def test_round_trip_keeps_every_field(tmp_path):
    episodes = [make_episode(23, 0), make_episode(7, 1, success=False)]
    write_episodes(tmp_path / "ds", episodes)
    loaded = read_episodes(tmp_path / "ds")
    assert len(loaded) == 2
    for a, b in zip(episodes, loaded):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.successes, b.successes)
        np.testing.assert_array_equal(a.config, b.config)
        assert (a.task, a.instruction, a.reset, a.seed, a.source) == (b.task, b.instruction, b.reset, b.seed, b.source)
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_frames"] == 30 and info["total_episodes"] == 2
    rewards = pq.read_table(tmp_path / "ds" / DATA_FILE).column("next.reward").to_pylist()
    assert rewards[22] == 0.0 and rewards[:22] == [-1.0] * 22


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
