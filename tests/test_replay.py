import numpy as np
import pytest

from midas.config import EnvConfig, ReplayConfig
from midas.data.replay import (SuccessBalancedReplay, TransitionBuffer, chunk_transition_spec, episode_to_chunks,
                               make_replay)
from midas.errors import MidasError
from tests.test_storage import make_episode

GAMMA = EnvConfig().gamma
SPEC = chunk_transition_spec(39, 10, 4)


def transitions(n, marker=0.0):
    return {"state": np.full((n, 39), marker, np.float32), "chunk": np.zeros((n, 10, 4), np.float32),
            "reward": -np.ones(n, np.float32), "next_state": np.zeros((n, 39), np.float32),
            "terminal": np.zeros(n, np.float32), "steps": np.full(n, 10, np.int32),
            "discount": np.full(n, GAMMA**10, np.float32)}


def test_demo_becomes_chunks_of_c_consecutive_actions():
    episode = make_episode(length=25)
    chunks = episode_to_chunks(episode, EnvConfig())
    assert chunks["chunk"].shape == (3, 10, 4)
    np.testing.assert_array_equal(chunks["chunk"][1], episode.actions[10:20])
    np.testing.assert_array_equal(chunks["chunk"][2, :5], episode.actions[20:25])
    np.testing.assert_array_equal(chunks["chunk"][2, 5:], np.repeat(episode.actions[24:25], 5, axis=0))
    np.testing.assert_array_equal(chunks["steps"], [10, 10, 5])
    np.testing.assert_array_equal(chunks["reward"], [-1, -1, 0])
    np.testing.assert_array_equal(chunks["terminal"], [0, 0, 1])
    np.testing.assert_allclose(chunks["discount"], [GAMMA**10, GAMMA**10, GAMMA**5], rtol=1e-6)
    np.testing.assert_array_equal(chunks["state"], episode.states[[0, 10, 20]])
    np.testing.assert_array_equal(chunks["next_state"], episode.states[[10, 20, 25]])


def test_stride_one_takes_a_chunk_window_at_every_step():
    episode = make_episode(length=25)
    windows = episode_to_chunks(episode, EnvConfig(), stride=1)
    assert windows["chunk"].shape == (25, 10, 4)
    np.testing.assert_array_equal(windows["chunk"][3], episode.actions[3:13])
    np.testing.assert_array_equal(windows["state"], episode.states[:25])
    np.testing.assert_array_equal(windows["next_state"][3], episode.states[13])
    # the windows whose steps reach the success (the last step, 24) end the episode there, cut short
    np.testing.assert_array_equal(windows["terminal"], [0] * 15 + [1] * 10)
    np.testing.assert_array_equal(windows["steps"][13:], [10, 10, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1])
    np.testing.assert_array_equal(windows["next_state"][15:], np.repeat(episode.states[25:26], 10, axis=0))
    with pytest.raises(ValueError, match="stride"):
        episode_to_chunks(episode, EnvConfig(), stride=0)


def test_failed_episode_has_no_terminal():
    chunks = episode_to_chunks(make_episode(length=20, success=False), EnvConfig())
    np.testing.assert_array_equal(chunks["terminal"], [0, 0])
    np.testing.assert_array_equal(chunks["reward"], [-1, -1])


def test_capacities_follow_the_paper():
    assert ReplayConfig().success_capacity == 500_000
    assert ReplayConfig(capacity=5_000).success_capacity == 10_000


def test_both_buffers_start_with_the_demonstrations():
    demos = [make_episode(25, 0), make_episode(31, 1)]
    replay = make_replay(demos, EnvConfig(), ReplayConfig())
    assert len(replay.main) == len(replay.success) == 3 + 4
    with pytest.raises(MidasError, match="never succeeds"):
        make_replay([make_episode(10, success=False)], EnvConfig(), ReplayConfig())


def test_mixture_is_51_plus_13_once_the_success_buffer_is_large_enough():
    replay = SuccessBalancedReplay(SPEC, ReplayConfig())
    replay.add_episode(transitions(100, marker=0.0), succeeded=False)
    replay.add_episode(transitions(19, marker=1.0), succeeded=True)
    rng = np.random.default_rng(0)
    assert replay.split(64) == (64, 0)  # 19 < minimum size 20: main buffer only
    assert not replay.sample(64, rng)["from_success"].any()
    replay.add_episode(transitions(1, marker=1.0), succeeded=True)
    assert replay.split(64) == (51, 13)
    batch = replay.sample(64, rng)
    assert batch["from_success"].sum() == 13 and len(batch["reward"]) == 64
    # Rows marked as drawn from B_succ really come from it (marker 1); the others from all of B.
    assert np.all(batch["state"][batch["from_success"], 0] == 1.0)
    assert len(replay.main) == 120 and len(replay.success) == 20


def test_ring_buffer_overwrites_the_oldest():
    buffer = TransitionBuffer(5, SPEC)
    buffer.add(transitions(3, marker=1.0))
    buffer.add(transitions(4, marker=2.0))
    assert len(buffer) == 5
    markers = sorted(buffer.arrays()["state"][:, 0].tolist())
    assert markers == [1.0, 2.0, 2.0, 2.0, 2.0]


def test_bad_transitions_are_refused():
    buffer = TransitionBuffer(10, SPEC)
    bad = transitions(2)
    bad["chunk"] = np.zeros((2, 9, 4), np.float32)
    with pytest.raises(MidasError, match="'chunk' has shape"):
        buffer.add(bad)
    bad = transitions(2)
    bad["reward"][0] = np.nan
    with pytest.raises(MidasError, match="NaN"):
        buffer.add(bad)


def test_save_load_round_trip(tmp_path):
    replay = SuccessBalancedReplay(SPEC, ReplayConfig(capacity=50))
    replay.add_episode(transitions(30, 1.0), succeeded=True)
    replay.add_episode(transitions(30, 2.0), succeeded=False)
    replay.save(tmp_path / "replay")
    restored = SuccessBalancedReplay(SPEC, ReplayConfig(capacity=50))
    restored.load(tmp_path / "replay")
    a, b = replay.sample(64, np.random.default_rng(3)), restored.sample(64, np.random.default_rng(3))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    restored.add_episode(transitions(5, 3.0), succeeded=False)  # ring position survived: overwrites the oldest
    replay.add_episode(transitions(5, 3.0), succeeded=False)
    np.testing.assert_array_equal(replay.main.arrays()["state"], restored.main.arrays()["state"])
    with pytest.raises(MidasError, match="missing or malformed"):
        restored.load(tmp_path / "nowhere")


def test_recording_past_the_first_success_is_not_part_of_the_chunked_episode():
    episode = make_episode(length=25)
    episode.successes[12] = True  # first success at step 13; steps 14-25 were recorded after it
    chunks = episode_to_chunks(episode, EnvConfig())
    np.testing.assert_array_equal(chunks["steps"], [10, 3])
    np.testing.assert_array_equal(chunks["terminal"], [0, 1])


def test_empty_add_is_a_no_op_and_mismatched_state_is_refused(tmp_path):
    replay = SuccessBalancedReplay(SPEC, ReplayConfig(capacity=50))
    replay.add_episode(transitions(0), succeeded=True)
    assert len(replay.main) == 0
    replay.add_episode(transitions(10), succeeded=True)
    replay.save(tmp_path / "replay")
    with pytest.raises(MidasError, match="missing or malformed"):
        SuccessBalancedReplay(SPEC, ReplayConfig(capacity=20)).load(tmp_path / "replay")
