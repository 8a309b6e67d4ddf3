import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import midas.envs  # noqa: F401  (registers midas/<task>-v3)
from midas.envs.experts import ScriptedExpert, run_expert_episode
from midas.envs.gym_env import ChunkedMetaWorldGymEnv, env_id, make_observation_space, make_vector_env
from midas.envs.metaworld_env import ChunkedMetaWorldEnv
from midas.envs.resets import task_variation
from midas.envs.tasks import TASKS
from midas.errors import MidasError

C = 10
# Expert demo lengths at variation 0: door-unlock 41, reach 51, button-press-topdown 64 (successes mid-chunk),
# door-lock 117, past LIMIT (truncated mid-chunk). reach has a 6-value configuration, the others 3.
VECTOR_TASKS = ("door-unlock", "reach", "button-press-topdown", "door-lock")
LIMIT = 105


@pytest.mark.parametrize("task", ["door-lock", "reach"])
def test_check_env_passes_on_a_registered_id_without_warnings(task):
    env = gym.make(env_id(task))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    checker = [str(w.message) for w in caught if "gymnasium" in w.filename]
    assert checker == []
    env.close()


def test_every_task_is_registered_and_every_instruction_fits_the_space():
    space = make_observation_space()["instruction"]
    for name, spec in TASKS.items():
        assert gym.spec(f"midas/{name}-v3").kwargs == {"task": name}
        for text in (spec.instruction, *spec.paraphrases):
            assert space.contains(text), text


@pytest.fixture(scope="module")
def demo_envs():
    """The four tasks' gymnasium envs at variation 0 and each task's expert actions, replayed open-loop in chunks."""
    envs, actions = [], []
    for i, task in enumerate(VECTOR_TASKS):
        episode = run_expert_episode(ChunkedMetaWorldEnv(task, "fixed", seed=0), ScriptedExpert(task), seed=0)
        assert episode.success
        actions.append(episode.actions)
        envs.append(ChunkedMetaWorldGymEnv(task, "fixed", max_primitive_steps=LIMIT, seed=i))
    return envs, actions


def next_chunks(actions, chunk_index):
    out = np.zeros((len(actions), C, 4), np.float32)  # [N, C, A]; zeros past the demo's end
    for i, (demo, k) in enumerate(zip(actions, chunk_index)):
        part = demo[k * C : (k + 1) * C]
        out[i, : len(part)] = part
    return out


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_vector_env_of_four_tasks_runs_200_chunks_and_reward_zero_means_success(demo_envs, mode):
    envs, actions = demo_envs
    vec = SyncVectorEnv([lambda e=e: e for e in envs], autoreset_mode=mode)  # the built envs, reused
    vec.reset(seed=0)
    chunk_index = np.zeros(len(envs), int)
    successes = mid_chunk_successes = truncations = reset_steps = 0
    for _ in range(200):
        obs, reward, terminated, truncated, info = vec.step(next_chunks(actions, chunk_index))
        assert obs["state"].shape == (4, 39) and len(obs["instruction"]) == 4
        for i in range(len(envs)):
            if mode == AutoresetMode.NEXT_STEP and not info.get("_steps", np.zeros(4, bool))[i]:
                # The step after an episode's end: the vector env reset this copy, ran no chunk, reports 0.0.
                assert reward[i] == 0.0 and "config" in info and info["_config"][i]
                reset_steps += 1
                chunk_index[i] = 0
                continue
            ended = terminated[i] or truncated[i]
            chunk = info["final_info"] if mode == AutoresetMode.SAME_STEP and ended else info
            success, steps = chunk["success"][i], chunk["steps"][i]
            assert (reward[i] == 0.0) == success == terminated[i]
            assert chunk["step_valid"][i].sum() == steps and not chunk["step_states"][i][steps:].any()
            successes += success
            mid_chunk_successes += success and steps < C
            truncations += truncated[i]
            chunk_index[i] = 0 if ended and mode == AutoresetMode.SAME_STEP else chunk_index[i] + 1
    assert successes >= 60 and mid_chunk_successes == successes  # all three demos end mid-chunk
    assert truncations >= 5  # door-lock at 105 steps, the last chunk 5 steps
    assert (reset_steps > 0) == (mode == AutoresetMode.NEXT_STEP)


def test_chunk_info_is_padded_to_the_chunk_length_with_a_mask():
    env = gym.make("midas/door-lock-v3", reset="fixed", max_primitive_steps=25)
    obs, info = env.reset(seed=0)
    assert info["config_size"] == 3 and not info["config"][3:].any()
    np.testing.assert_allclose(info["config"][:3], task_variation("door-lock", 0))
    outcomes = [env.step(np.zeros((C, 4), np.float32)) for _ in range(3)]
    assert [o[1:4] for o in outcomes] == [(-1.0, False, False), (-1.0, False, False), (-1.0, False, True)]
    last = outcomes[-1][4]
    assert last["steps"] == 5 and last["step_valid"].tolist() == [True] * 5 + [False] * 5
    assert last["step_states"].shape == (C, 39) and not last["step_states"][5:].any() and last["step_states"][4].any()
    np.testing.assert_array_equal(last["step_states"][4], outcomes[-1][0]["state"])


def test_make_kwargs_reach_the_env():
    env = gym.make("midas/box-close-v3", reset="near:0.02", chunk_size=5, seed=3).unwrapped
    assert env.action_space.shape == (5, 4) and env.chunked_env.config.chunk_size == 5
    first = env.reset()[1]["config"]
    again = gym.make("midas/box-close-v3", reset="near:0.02", chunk_size=5, seed=3).unwrapped.reset()[1]["config"]
    np.testing.assert_array_equal(first, again)  # the make seed starts the stream of configurations


def test_make_vec_copies_start_from_different_configurations():
    vec = gym.make_vec("midas/door-lock-v3", num_envs=2, max_primitive_steps=50)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    _, info = vec.reset()
    assert not np.allclose(info["config"][0], info["config"][1])


def test_bad_inputs_get_one_clear_error():
    with pytest.raises(gym.error.NameNotFound, match="Did you mean: `door-lock`"):
        gym.make("midas/door-lok-v3")
    with pytest.raises(MidasError, match="Unknown task 'door-lok'.*Did you mean 'door-lock'"):
        make_vector_env(["door-unlock", "door-lok"])
    with pytest.raises(MidasError, match="Unknown task"):
        ChunkedMetaWorldGymEnv("door-lok")
    with pytest.raises(MidasError, match="expected 1 to 256 letters"):
        ChunkedMetaWorldGymEnv("door-lock", instruction="lock the door\n")
    with pytest.raises(MidasError, match="Render mode 'human'"):
        ChunkedMetaWorldGymEnv("door-lock", render_mode="human")
    env = gym.make("midas/door-lock-v3")
    with pytest.raises(MidasError, match="Reset options"):
        env.reset(options={"reset": "fixed"})
