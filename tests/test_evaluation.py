import numpy as np
import pytest
import torch

from midas.config import EnvConfig
from midas.errors import MidasError
from midas.evaluation import evaluate, wilson_interval


class ReplayPolicy:
    """Replays a recorded expert episode chunk by chunk: succeeds from the recorded configuration."""

    noise_shape = (10, 4)

    def __init__(self, actions):
        self.actions = actions
        self.calls = 0

    def sample(self, obs, noise=None):
        b = len(obs["state"])
        chunk = np.zeros((10, 4), np.float32)
        part = self.actions[10 * self.calls:10 * self.calls + 10]
        chunk[:len(part)] = part
        self.calls += 1
        return torch.from_numpy(np.repeat(chunk[None], b, axis=0))


class StillPolicy:
    noise_shape = (10, 4)

    def sample(self, obs, noise=None):
        assert noise.shape == (len(obs["state"]), 10, 4)
        return torch.zeros(len(obs["state"]), 10, 4)


def test_wilson_interval():
    lo, hi = wilson_interval(0, 50)
    assert lo == 0.0 and 0.05 < hi < 0.09
    lo, hi = wilson_interval(25, 50)
    assert lo < 0.5 < hi and hi - lo == pytest.approx(0.27, abs=0.01)


def test_replayed_expert_succeeds_and_still_policy_times_out(door_unlock_demo):
    result = evaluate(ReplayPolicy(door_unlock_demo.actions), "door-unlock", episodes=1, reset="fixed", quiet=True)
    assert result.success_rate == 1.0 and result.lengths == [door_unlock_demo.length]
    still = evaluate(StillPolicy(), "door-unlock", episodes=3, reset="fixed", num_envs=2, quiet=True,
                     env_config=EnvConfig(max_episode_steps=30))
    assert still.success_rate == 0.0 and still.lengths == [30, 30, 30] and still.mean_success_length is None
    assert still.ci95[0] == 0.0


def test_bad_evaluation_requests():
    with pytest.raises(MidasError, match="evaluation episodes"):
        evaluate(StillPolicy(), "door-unlock", episodes=0)
    with pytest.raises(MidasError, match="Unknown task"):
        evaluate(StillPolicy(), "door-unlok", episodes=1)

    class WrongChunk(StillPolicy):
        noise_shape = (8, 4)

    with pytest.raises(MidasError, match="chunks of shape"):
        evaluate(WrongChunk(), "door-unlock", episodes=1)


def test_recorded_rollouts_are_the_evaluated_episodes(door_unlock_demo):
    record = []
    result = evaluate(ReplayPolicy(door_unlock_demo.actions), "door-unlock", episodes=1, reset="fixed", quiet=True,
                      record=record)
    (episode,) = record
    assert episode.success and episode.length == result.lengths[0] and episode.source == "rollout"
    np.testing.assert_allclose(episode.actions, door_unlock_demo.actions, atol=1e-6)
    np.testing.assert_allclose(episode.states, door_unlock_demo.states, atol=1e-5)  # same fixed scene, same actions
    still = []
    evaluate(StillPolicy(), "door-unlock", episodes=3, reset="fixed", num_envs=2, quiet=True, record=still,
             env_config=EnvConfig(max_episode_steps=30))
    assert [ep.length for ep in still] == [30, 30, 30] and not any(ep.success for ep in still)


class CountingPolicy(StillPolicy):
    """Stands still and counts the chunks it is asked for."""

    def __init__(self):
        self.batches = 0

    def sample(self, obs, noise=None):
        self.batches += 1
        return super().sample(obs, noise)


def test_executing_part_of_each_chunk_queries_the_policy_more_often(door_unlock_demo):
    config = EnvConfig(max_episode_steps=30)
    whole, cut = CountingPolicy(), CountingPolicy()
    evaluate(whole, "door-unlock", episodes=1, reset="fixed", quiet=True, env_config=config)
    result = evaluate(cut, "door-unlock", episodes=1, reset="fixed", quiet=True, env_config=config, execute_steps=4)
    assert (whole.batches, cut.batches) == (3, 8) and result.lengths == [30]  # 30 steps: 10 + 10 + 10; 4 x 7 + 2
    # the replayed expert still succeeds when only 10 of each chunk are executed; cut to 5 its chunks would skip
    # half of the recorded actions, so it must fail where the whole chunk succeeds
    assert evaluate(ReplayPolicy(door_unlock_demo.actions), "door-unlock", episodes=1, reset="fixed", quiet=True,
                    execute_steps=10).success_rate == 1.0
    assert evaluate(ReplayPolicy(door_unlock_demo.actions), "door-unlock", episodes=1, reset="fixed", quiet=True,
                    execute_steps=5).success_rate == 0.0
    for bad in (0, 11):
        with pytest.raises(MidasError, match="Executed actions per chunk"):
            evaluate(StillPolicy(), "door-unlock", episodes=1, execute_steps=bad)
