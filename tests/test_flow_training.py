import numpy as np
import pytest

from midas.config import FlowTrainConfig
from midas.data.episodes import Episode
from midas.errors import MidasError
from midas.flow_training import ChunkDataset, learning_rate


def episode(task, length, offset=0.0):
    actions = np.arange(length * 4, dtype=np.float32).reshape(length, 4) / 100 + offset
    return Episode(task=task, instruction=f"do {task}", states=np.zeros((length + 1, 39)), actions=actions,
                   successes=np.r_[np.zeros(length - 1, bool), True])


def test_chunks_are_the_next_actions_padded_with_the_last():
    data = ChunkDataset.from_episodes([episode("a", 12)], chunk_size=10)
    assert data.chunks.shape == (12, 10, 4)
    np.testing.assert_array_equal(data.chunks[0], episode("a", 12).actions[:10])
    np.testing.assert_array_equal(data.chunks[5][:7], episode("a", 12).actions[5:12])
    np.testing.assert_array_equal(data.chunks[5][7:], np.repeat(episode("a", 12).actions[-1:], 3, axis=0))


def test_batches_are_task_balanced_and_use_the_given_instructions():
    data = ChunkDataset.from_episodes([episode("a", 200), episode("b", 10)], chunk_size=10,
                                      instructions={"a": ["a1", "a2"], "b": ["b1"]})
    batch = data.sample(np.random.default_rng(0), 4000)
    texts = batch["obs"]["instruction"]
    share_b = sum(t == "b1" for t in texts) / len(texts)
    assert 0.45 < share_b < 0.55  # 10 of 210 samples, but half of every batch
    assert {"a1", "a2", "b1"} == set(texts)


def test_no_episodes_is_an_error():
    with pytest.raises(MidasError, match="No episodes"):
        ChunkDataset.from_episodes([], chunk_size=10)


def test_learning_rate_warms_up_then_follows_the_cosine_to_min():
    config = FlowTrainConfig(peak_lr=1e-3, min_lr=1e-4, warmup_steps=10, decay_steps=100)
    assert learning_rate(0, config) == pytest.approx(1e-4)
    assert learning_rate(9, config) == pytest.approx(1e-3)
    assert learning_rate(10, config) == pytest.approx(1e-3)
    assert learning_rate(60, config) == pytest.approx(5.5e-4)
    assert learning_rate(110, config) == pytest.approx(1e-4)
    assert learning_rate(500, config) == pytest.approx(1e-4)
    paper = FlowTrainConfig()  # stopped at 16k of a 100k-step cosine: still well above the floor
    assert learning_rate(paper.steps - 1, paper) > 0.9 * paper.peak_lr
