"""The scripted experts' held action noise (pretrain.expert_noise_std): what is executed, stored and refused."""

import numpy as np
import pytest

from midas.config import EnvConfig
from midas.data.episodes import read_info
from midas.envs.experts import ScriptedExpert, collect_demonstrations, run_expert_episode
from midas.envs.metaworld_env import ChunkedMetaWorldEnv
from midas.envs.registry import tasks_family
from midas.errors import MidasError
from midas.policies.generalist.pretrain import collect_task_demos

TASK, C = "door-unlock", 10


def expert_episode(noise_std=0.0, noise_label="executed"):
    return run_expert_episode(ChunkedMetaWorldEnv(TASK, "fixed", seed=0), ScriptedExpert(TASK), seed=3,
                              noise_std=noise_std, noise_label=noise_label)


def offsets(episode):
    """(stored action - the clean expert action at the stored state, whether the noisy action was clipped)."""
    expert = ScriptedExpert(TASK)  # Meta-World's scripted policies are stateless
    clean = np.stack([expert.act(s) for s in episode.states[:-1]])
    raw = episode.actions - clean
    return raw, np.abs(episode.actions) >= 1.0 - 1e-6


def test_without_noise_the_stored_actions_are_the_experts():
    raw, _ = offsets(expert_episode())
    np.testing.assert_array_equal(raw, 0.0)


def test_the_noise_is_held_for_a_chunk_and_drawn_anew_at_the_next():
    raw, clipped = offsets(expert_episode(0.2))
    assert len(raw) > 2 * C
    for start in (0, C):  # within a chunk, every unclipped value carries the chunk's one offset
        window, free = raw[start:start + C], ~clipped[start:start + C]
        for dim in range(raw.shape[1]):
            values = window[free[:, dim], dim]
            np.testing.assert_allclose(values, values[0] if len(values) else values, atol=1e-6)
    assert np.abs(raw).max() > 0.01
    free_both = ~clipped[0] & ~clipped[C]
    assert np.any(np.abs(raw[0] - raw[C])[free_both] > 1e-4)  # a new draw per chunk


def test_recovery_demos_store_the_experts_action_on_the_path_the_noise_made():
    noisy, clean = expert_episode(0.2, noise_label="expert"), expert_episode()
    raw, _ = offsets(noisy)
    np.testing.assert_array_equal(raw, 0.0)  # the stored action is the expert's at every stored state ...
    steps = min(clean.length, noisy.length)  # ... and those states are off the clean path
    assert np.abs(noisy.states[1:steps] - clean.states[1:steps]).max() > 1e-3


def test_an_unknown_noise_label_is_refused():
    with pytest.raises(MidasError, match="label is 'both'"):
        collect_demonstrations(ChunkedMetaWorldEnv(TASK, "fixed", seed=0), 1, seed=0, noise_std=0.1, noise_label="both")


def test_a_negative_noise_std_is_refused():
    with pytest.raises(MidasError, match="noise std is -0.1"):
        collect_demonstrations(ChunkedMetaWorldEnv(TASK, "fixed", seed=0), 1, seed=0, noise_std=-0.1)


def test_pretraining_demos_record_their_noise_and_refuse_a_folder_of_other_noise(tmp_path):
    family = tasks_family([TASK])
    episodes = collect_task_demos(tmp_path, TASK, 2, 0, EnvConfig(), family, noise_std=0.1)
    assert len(episodes) == 2
    assert read_info(tmp_path / "demos" / TASK)["midas"]["collection"]["expert_noise_std"] == 0.1
    again = collect_task_demos(tmp_path, TASK, 2, 0, EnvConfig(), family, noise_std=0.1)  # read back, not recollected
    np.testing.assert_array_equal(again[0].actions, episodes[0].actions)
    with pytest.raises(MidasError, match="expert noise std 0.1: expected 0.0"):
        collect_task_demos(tmp_path, TASK, 2, 0, EnvConfig(), family, noise_std=0.0)
