"""benchmarks/failure_map.py: distance bins, the failure kinds and the paired table, on made-up episodes and on a
short real evaluation."""

import json

import numpy as np

from midas.data.episodes import Episode
from tests.fixtures import load_benchmark


def episode(config, start, end, peak_z, success, goal=(0.5, 0.0, 0.0)):
    """A 3-step Meta-World-shaped episode whose object goes from ``start`` to ``end``, rising to ``peak_z`` midway."""
    states = np.zeros((4, 39), dtype=np.float32)
    states[:, 36:39] = goal
    states[0, 4:7], states[3, 4:7] = start, end
    states[1, 4:7] = states[2, 4:7] = [*end[:2], peak_z]
    return Episode(task="door-unlock", instruction="unlock the door", states=states, actions=np.zeros((3, 4)),
                   successes=np.array([False, False, success]), config=np.asarray(config, dtype=np.float64))


def test_failure_kinds_distance_bins_and_closest_approach():
    script = load_benchmark("failure_map")
    x = script.first_object((("hand", 0, 3), ("gripper", 3, 4), ("object_1", 4, 11), ("goal", 36, 39)))
    assert x == 4
    demo_configs = np.array([[0.0, 0.0]])
    episodes = [
        episode([0.01, 0], (0, 0, 0), (0.0, 0.0, 0.0), 0.0, False),  # near, object never moved
        episode([0.02, 0], (0, 0, 0), (0.10, 0.0, 0.0), 0.0, False),  # near, pushed 10 cm, never lifted
        episode([0.10, 0], (0, 0, 0), (0.10, 0.0, 0.0), 0.05, False),  # mid, lifted 5 cm
        episode([0.11, 0], (0, 0, 0), (0.0, 0.0, 0.0), 0.0, True),  # mid, success
        episode([0.30, 0], (0, 0, 0), (0.0, 0.0, 0.0), 0.0, True),  # far, success
        episode([0.40, 0], (0, 0, 0), (0.03, 0.0, 0.0), 0.0, True),  # far, success
    ]
    facts = script.episode_facts(episodes, demo_configs, x, goal=36)
    np.testing.assert_allclose(facts["distance"], [0.01, 0.02, 0.10, 0.11, 0.30, 0.40])
    np.testing.assert_allclose(facts["lifted"], [0, 0, 0.05, 0, 0, 0], atol=1e-7)
    summary = script.summarise(facts, np.array([0.05, 0.2]), threshold=0.02)
    assert [b["episodes"] for b in summary["by_distance"]] == [2, 2, 2]
    assert [b["successes"] for b in summary["by_distance"]] == [0, 1, 2]
    assert (summary["failed_object_still"], summary["failed_object_moved_not_lifted"],
            summary["failed_object_lifted"]) == (1, 1, 1)
    # the failures' closest approaches to the goal at x = 0.5: 0.5 (never moved), then 0.4 and 0.4 (ended at x = 0.1)
    assert abs(summary["failed_median_closest_to_goal"] - 0.4) < 1e-6


def test_two_policies_on_the_same_episodes(tiny_base, tiny_stage1, door_unlock_demos, tmp_path):
    script = load_benchmark("failure_map")
    out = tmp_path / "map.json"
    code = script.main(["--task", "door-unlock", "--demos", str(door_unlock_demos), "--policy", str(tiny_base),
                        "--policy", str(tiny_stage1), "--label", "base", "--label", "stage I", "--episodes", "3",
                        "--seed", "5", "--json", str(out), "--quiet"])
    assert code == 0
    record = json.loads(out.read_text())
    first, second = record["policies"]
    assert first["episodes"]["config"] == second["episodes"]["config"]  # the same scenes for both policies
    assert len(first["episodes"]["success"]) == 3
    paired = record["paired"]
    assert sum(paired.values()) == 3
    assert paired["both"] + paired["only_a"] == first["summary"]["successes"]


def test_a_label_per_policy_is_required(tiny_base, door_unlock_demos, tmp_path, capsys):
    script = load_benchmark("failure_map")
    out = tmp_path / "map.json"
    code = script.main(["--task", "door-unlock", "--demos", str(door_unlock_demos), "--policy", str(tiny_base),
                        "--label", "a", "--label", "b", "--episodes", "1", "--json", str(out), "--quiet"])
    assert code == 2 and not out.exists()
    assert "one label per policy" in capsys.readouterr().err


def test_replay_episodes_skip_the_demonstration_and_split_at_resets(tmp_path):
    from safetensors.numpy import save_file

    script = load_benchmark("failure_map")
    rng = np.random.default_rng(0)
    demo = episode([0.0, 0], (0, 0, 0), (0.1, 0, 0), 0.05, True)
    # the main buffer: two demonstration chunks, then a collected episode of 2 chunks (failed) and an online one of
    # 3 chunks that ends in success
    demo_rows = [demo.states[0], demo.states[1]]
    first, second = rng.normal(size=(3, 39)), rng.normal(size=(4, 39))
    states = np.stack([*demo_rows, first[0], first[1], second[0], second[1], second[2]]).astype(np.float32)
    next_states = np.stack([demo.states[2], demo.states[3], first[1], first[2], second[1], second[2],
                            second[3]]).astype(np.float32)
    terminal = np.array([0, 1, 0, 0, 0, 0, 1], dtype=np.float32)
    (tmp_path / "state" / "replay").mkdir(parents=True)
    save_file({"state": states, "next_state": next_states, "terminal": terminal},
              str(tmp_path / "state" / "replay" / "main.safetensors"))
    (tmp_path / "state" / "replay" / "replay.json").write_text(
        json.dumps({"main": {"capacity": 100, "size": len(states), "next": len(states)}}))
    rollouts = script.replay_episodes(tmp_path, [demo], warmup_chunks=2)
    np.testing.assert_array_equal(rollouts["state"], np.stack([first[0], second[0]]).astype(np.float32))
    assert rollouts["success"].tolist() == [False, True]
    assert rollouts["online"].tolist() == [False, True]


def test_replay_of_a_folder_without_a_buffer_is_refused(tmp_path):
    import pytest

    from midas.errors import MidasError

    script = load_benchmark("failure_map")
    with pytest.raises(MidasError, match="no replay buffer"):
        script.replay_episodes(tmp_path, [], warmup_chunks=0)


def test_replay_rows_bin_the_runs_episodes_like_the_evaluation(tmp_path):
    from safetensors.numpy import save_file

    script = load_benchmark("failure_map")
    demo = episode([0.0, 0], (0, 0, 0), (0.1, 0, 0), 0.05, True)

    def start(object_x):  # a reset state with the first object at (object_x, 0, 0) and the goal where the demo's is
        state = demo.states[0].copy()
        state[4] = object_x
        return state

    # three episodes of one chunk each: collected near (lost), online near (won) and online far (lost)
    states = np.stack([start(0.01), start(0.02), start(0.3)])
    next_states = states + 1.0
    (tmp_path / "state" / "replay").mkdir(parents=True)
    save_file({"state": states, "next_state": next_states, "terminal": np.array([0, 1, 0], dtype=np.float32)},
              str(tmp_path / "state" / "replay" / "main.safetensors"))
    (tmp_path / "state" / "replay" / "replay.json").write_text(
        json.dumps({"main": {"capacity": 100, "size": len(states), "next": len(states)}}))
    (tmp_path / "config.json").write_text(json.dumps({"config": {"stage2": {"algorithm": "midas",
                                                                            "warmup_env_steps": 1}}}))
    evaluation = {"first_state": np.stack([start(0.05), start(0.2)]), "distance": np.array([0.05, 0.2])}
    rows = script.replay_rows(tmp_path, [demo], evaluation, np.array([0.1, 0.25]), x=4, goal=36)
    assert rows["proxy_matches_config_distance"]
    assert rows["collect"] == [{"episodes": 1, "successes": 0}, {"episodes": 0, "successes": 0},
                               {"episodes": 0, "successes": 0}]
    assert rows["online"] == [{"episodes": 1, "successes": 1}, {"episodes": 0, "successes": 0},
                              {"episodes": 1, "successes": 0}]
