"""Parity with LeRobot's own reader and writer: skipped unless LeRobot imports (scripts/lerobot_parity.sh makes a
separate environment with LeRobot 0.4.4 and runs this file; the main environment and CI do not have LeRobot).

midas -> LeRobot: LeRobot reads a midas dataset's frames, tasks (the instruction as a string) and stats, and appends
episodes to it; midas -> LeRobot -> midas: midas reads the appended dataset back. LeRobot -> midas: a dataset LeRobot
creates from scratch reads in midas."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

lerobot = pytest.importorskip("lerobot", reason="LeRobot is not installed here: scripts/lerobot_parity.sh runs this")
from lerobot.datasets.compute_stats import compute_episode_stats  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

from midas.cli import main  # noqa: E402
from midas.data.episodes import EPISODES_FILE, UNKNOWN_SEED, Episode, read_episodes, write_episodes  # noqa: E402
from tests.test_storage import assert_same_episode, make_episode  # noqa: E402

APPENDED = [("lock the door", 6, True), ("open the drawer", 4, False)]  # a known task, then a new one


def midas_episodes() -> list[Episode]:
    episodes = [make_episode(12, 0), make_episode(7, 1, success=False), make_episode(9, 2)]
    episodes[1].task, episodes[1].instruction = "door-unlock", "unlock the door"
    return episodes


def frames_of(episodes: list[Episode]) -> dict[str, np.ndarray]:
    """What each frame of ``episodes`` holds, as midas means it."""
    successes = np.concatenate([ep.successes for ep in episodes])
    done = np.concatenate([np.arange(ep.length) == ep.length - 1 for ep in episodes])
    return {"observation.state": np.concatenate([ep.states[:-1] for ep in episodes]),
            "action": np.concatenate([ep.actions for ep in episodes]),
            "next.success": successes, "next.done": done, "next.reward": np.where(successes, 0.0, -1.0),
            "frame_index": np.concatenate([np.arange(ep.length) for ep in episodes]),
            "episode_index": np.concatenate([np.full(ep.length, i) for i, ep in enumerate(episodes)]),
            "task": np.array([ep.instruction for ep in episodes for _ in range(ep.length)])}


def lerobot_frames(dataset: LeRobotDataset) -> dict[str, np.ndarray]:
    items = [dataset[i] for i in range(len(dataset))]
    return {key: np.array([item[key] if key == "task" else item[key].numpy() for item in items]) for key in items[0]}


def assert_same_frames(ours: dict[str, np.ndarray], theirs: dict[str, np.ndarray]) -> None:
    for key, values in ours.items():
        np.testing.assert_array_equal(theirs[key].reshape(values.shape), values, err_msg=key)


def append(dataset: LeRobotDataset, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Record APPENDED through LeRobot's add_frame/save_episode; return each episode's states and actions."""
    rng, recorded = np.random.default_rng(seed), []
    for task, length, success in APPENDED:
        states = rng.normal(size=(length, 39)).astype(np.float32)
        actions = rng.uniform(-1, 1, size=(length, 4)).astype(np.float32)
        for t in range(length):
            reached = success and t == length - 1
            dataset.add_frame({"observation.state": states[t], "action": actions[t], "task": task,
                               "next.reward": np.array([0.0 if reached else -1.0], np.float32),
                               "next.success": np.array([reached]), "next.done": np.array([t == length - 1])})
        dataset.save_episode()
        recorded.append((states, actions))
    dataset.finalize()
    return recorded


def test_lerobot_reads_and_appends_to_a_midas_dataset(tmp_path, capsys):
    episodes = midas_episodes()
    root = write_episodes(tmp_path / "ds", episodes)
    dataset = LeRobotDataset(repo_id="midas/parity", root=root)

    # Frames and tasks: the instruction comes back as a string, and LeRobot finds each task's index.
    assert (len(dataset), dataset.meta.total_episodes) == (28, 3)
    theirs = lerobot_frames(dataset)
    assert_same_frames(frames_of(episodes), theirs)
    assert all(isinstance(task, str) for task in theirs["task"])
    assert [dataset.meta.get_task_index(t) for t in ("lock the door", "unlock the door")] == [0, 1]

    # Stats: LeRobot reads stats.json as midas wrote it, for every feature, with the quantiles ...
    written = json.loads((root / "meta/stats.json").read_text())
    assert set(dataset.meta.stats) == set(dataset.meta.features)
    for name, stats in written.items():
        for key, value in stats.items():
            np.testing.assert_allclose(dataset.meta.stats[name][key], value, err_msg=f"{name}/{key}")
    # ... and midas's per-episode stats are those LeRobot computes for the same frames (its quantiles are estimated
    # from a 5000-bin histogram: they agree to within two bins).
    rows = pq.read_table(root / EPISODES_FILE).to_pylist()
    for row in rows:
        lo, hi = row["dataset_from_index"], row["dataset_to_index"]
        frames = {key: np.stack([dataset.hf_dataset[i][key].numpy() for i in range(lo, hi)])
                  for key, feature in dataset.meta.features.items()}
        for name, stats in compute_episode_stats(frames, dataset.meta.features).items():
            span = np.asarray(row[f"stats/{name}/max"], float) - np.asarray(row[f"stats/{name}/min"], float)
            for key, value in stats.items():
                tolerance = 2 * span / 5000 + 1e-6 if key.startswith("q") else 1e-5 * (1 + np.abs(value))
                assert np.all(np.abs(np.asarray(row[f"stats/{name}/{key}"], float) - value) <= tolerance), (name, key)

    read = f"{len(dataset)} frames of {dataset.meta.total_episodes} episodes, tasks {list(dataset.meta.tasks.index)}"

    # LeRobot appends an episode of a known task and one of a new task, into new data and episodes files.
    recorded = append(dataset, seed=5)
    reopened = LeRobotDataset(repo_id="midas/parity", root=root)
    assert (len(reopened), reopened.meta.total_episodes, reopened.meta.total_tasks) == (38, 5, 3)
    assert reopened.meta.get_task_index("open the drawer") == 2
    assert {"q01", "q99"} <= set(reopened.meta.stats["action"])
    assert_same_frames(frames_of(episodes), {k: v[:28] for k, v in lerobot_frames(reopened).items()})

    # midas reads it back: its three episodes as written, LeRobot's two with the defaults of missing midas fields.
    back = read_episodes(root)
    assert len(back) == 5
    for a, b in zip(episodes, back):
        assert_same_episode(a, b)
    for (task, length, success), (states, actions), b in zip(APPENDED, recorded, back[3:]):
        np.testing.assert_array_equal(b.states, np.concatenate([states, states[-1:]]))
        np.testing.assert_array_equal(b.actions, actions)
        assert (b.instruction, b.length, b.success, b.seed) == (task, length, success, UNKNOWN_SEED)
    assert [b.task for b in back[3:]] == ["door-lock", "drawer-open"]

    # And what midas read back, written again, reads in LeRobot as the same frames.
    again = LeRobotDataset(repo_id="midas/again", root=write_episodes(tmp_path / "again", back))
    assert_same_frames(frames_of(back), lerobot_frames(again))
    with capsys.disabled():
        print(f"\n  midas -> LeRobot {lerobot.__version__}: read {read}, stats of {len(written)} features as written;"
              f" appended {len(APPENDED)} episodes ({sorted(p.name for p in (root / 'data/chunk-000').iterdir())})"
              f" -> midas read {len(back)} episodes, {sum(b.length for b in back)} frames, tasks"
              f" {[b.task for b in back]}")


def test_midas_reads_a_dataset_lerobot_creates(tmp_path, capsys):
    features = {"observation.state": {"dtype": "float32", "shape": (39,), "names": None},
                "action": {"dtype": "float32", "shape": (4,), "names": ["dx", "dy", "dz", "gripper"]},
                "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
                "next.success": {"dtype": "bool", "shape": (1,), "names": None},
                "next.done": {"dtype": "bool", "shape": (1,), "names": None}}
    root = tmp_path / "made-by-lerobot"
    dataset = LeRobotDataset.create(repo_id="midas/created", fps=80, features=features, root=root, robot_type="sawyer",
                                    use_videos=False)
    recorded = append(dataset, seed=9)
    episodes = read_episodes(root)
    assert [(ep.task, ep.instruction, ep.length, ep.success) for ep in episodes] == [
        ("door-lock", "lock the door", 6, True), ("drawer-open", "open the drawer", 4, False)]
    for (states, actions), ep in zip(recorded, episodes):
        np.testing.assert_array_equal(ep.states[:-1], states)
        np.testing.assert_array_equal(ep.actions, actions)
    assert main(["inspect", str(root)]) == 0
    with capsys.disabled():
        print(f"\n  LeRobot {lerobot.__version__} create/add_frame/save_episode -> midas: {len(episodes)} episodes,"
              f" {sum(ep.length for ep in episodes)} frames, tasks {[ep.task for ep in episodes]}")
