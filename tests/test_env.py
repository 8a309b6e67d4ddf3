import numpy as np
import pytest

from midas.config import EnvConfig
from midas.envs.metaworld_env import ChunkedMetaWorldEnv
from midas.envs.resets import FixedReset, NearReset, task_variation
from midas.errors import MidasError

GAMMA = EnvConfig().gamma


def replay_open_loop(episode, config):
    """Re-run a recorded expert episode's actions in chunks from the same seed and configuration."""
    env = ChunkedMetaWorldEnv(episode.task, "fixed", config, seed=0)
    env.reset(seed=episode.seed)
    c = config.chunk_size
    actions = np.concatenate([episode.actions, np.zeros((c, 4), np.float32)])  # pad past success
    results = []
    for start in range(0, 10 * config.max_episode_steps, c):
        obs, reward, terminated, truncated, info = env.step_chunk(actions[start : start + c])
        results.append((reward, terminated, truncated, info))
        if terminated or truncated:
            return env, results
    raise AssertionError("episode did not end")


def test_success_mid_chunk_gives_zero_reward_terminal_and_partial_discount(door_unlock_demo):
    success_step = door_unlock_demo.length  # the expert stops at its first success
    assert success_step % 10 != 0, "this test needs success to land mid-chunk"
    env, results = replay_open_loop(door_unlock_demo, EnvConfig())
    *before, last = results
    assert len(results) == -(-success_step // 10)
    for reward, terminated, truncated, info in before:
        assert (reward, terminated, truncated, info["steps"]) == (-1.0, False, False, 10)
        assert info["discount"] == pytest.approx(GAMMA**10)
    reward, terminated, truncated, info = last
    assert (reward, terminated, truncated) == (0.0, True, False)
    assert info["steps"] == success_step % 10 and info["success"]
    assert info["discount"] == pytest.approx(GAMMA ** (success_step % 10))
    assert env.steps == success_step
    with pytest.raises(MidasError, match="reset"):
        env.step_chunk(np.zeros((10, 4)))


def test_time_limit_truncates_without_terminal():
    env = ChunkedMetaWorldEnv("door-lock", "fixed", EnvConfig(max_episode_steps=25), seed=0)
    env.reset(seed=0)
    outcomes = [env.step_chunk(np.zeros((10, 4)))[1:] for _ in range(3)]
    assert [o[3]["steps"] for o in outcomes] == [10, 10, 5]
    assert [o[:3] for o in outcomes] == [(-1.0, False, False), (-1.0, False, False), (-1.0, False, True)]
    assert outcomes[-1][3]["discount"] == pytest.approx(GAMMA**5)


def test_success_on_the_last_allowed_step_is_terminal_not_truncated(door_unlock_demo):
    env, results = replay_open_loop(door_unlock_demo, EnvConfig(max_episode_steps=door_unlock_demo.length))
    reward, terminated, truncated, _ = results[-1]
    assert (reward, terminated, truncated) == (0.0, True, False)


@pytest.mark.parametrize("chunk, message", [(np.zeros((9, 4)), "shape"), (np.zeros((10, 3)), "shape"),
                                            (np.full((10, 4), np.nan), "NaN")])
def test_bad_chunks_are_refused(chunk, message):
    env = ChunkedMetaWorldEnv("door-lock", "fixed", seed=0)
    env.reset(seed=0)
    with pytest.raises(MidasError, match=message):
        env.step_chunk(chunk)


def configs(env, n, seed):
    env.reset(seed=seed)
    out = [env.last_config.copy()]
    for _ in range(n - 1):
        env.reset()
        out.append(env.last_config.copy())
    return np.array(out)


@pytest.mark.parametrize("spec", ["full", "near:0.05"])
def test_same_seed_same_sequence_of_initial_states(spec):
    a = ChunkedMetaWorldEnv("box-close", spec, seed=0)
    b = ChunkedMetaWorldEnv("box-close", spec, seed=0)
    first, second = configs(a, 4, seed=7), configs(b, 4, seed=7)
    np.testing.assert_array_equal(first, second)
    assert not np.allclose(first, configs(a, 4, seed=8))
    assert len({tuple(c) for c in first}) == 4
    # The observed initial state follows the configuration too.
    a.reset(seed=3)
    b.reset(seed=3)
    np.testing.assert_array_equal(a.reset()[0]["state"], b.reset()[0]["state"])


@pytest.mark.parametrize("task", ["box-close", "door-lock", "bin-picking"])
def test_near_resets_stay_within_the_radius_of_the_centre(task):
    radius = 0.03
    env = ChunkedMetaWorldEnv(task, f"near:{radius}", seed=0)
    center = np.array(task_variation(task, 0))
    sampled = configs(env, 15, seed=1)
    offsets = (sampled - center).reshape(len(sampled), -1, 3)
    xy_distance = np.linalg.norm(offsets[..., :2], axis=-1)
    assert np.all(xy_distance <= radius + 1e-9)
    assert np.all(offsets[..., 2] == 0)
    assert xy_distance.max() > radius / 2  # the resets really are displaced


def test_near_sampler_is_uniform_in_the_disk():
    dist = NearReset(center=(0.0, 0.0, 0.0), radius=1.0)
    rng = np.random.default_rng(0)
    points = np.array([dist.sample(np.full(3, -2.0), np.full(3, 2.0), rng) for _ in range(4000)])
    r = np.linalg.norm(points[:, :2], axis=1)
    assert r.max() <= 1.0
    assert np.mean(r < 0.5) == pytest.approx(0.25, abs=0.03)  # area fraction of the inner half-radius disk


def test_full_resets_stay_inside_the_task_reset_space():
    env = ChunkedMetaWorldEnv("hand-insert", "full", seed=0)
    space = env.raw._random_reset_space
    sampled = configs(env, 10, seed=0)
    assert np.all(sampled >= space.low) and np.all(sampled <= space.high)


def test_invalid_fixed_configuration_is_an_error_not_a_hang():
    config = np.array(task_variation("box-close", 0))
    config[3:5] = config[0:2]  # goal on top of the box: violates the task's 0.25 m separation
    env = ChunkedMetaWorldEnv("box-close", FixedReset(tuple(config)), seed=0)
    with pytest.raises(MidasError, match="invalid box-close scene"):
        env.reset(seed=0)


def test_observation_and_instruction():
    env = ChunkedMetaWorldEnv("door-lock", "fixed", seed=0)
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (39,) and obs["state"].dtype == np.float32
    assert obs["instruction"] == "lock the door"
    assert env.chunk_shape == (10, 4)
    np.testing.assert_allclose(info["config"], task_variation("door-lock", 0))


def test_a_failed_reset_leaves_no_episode_to_step():
    env = ChunkedMetaWorldEnv("box-close", "fixed", seed=0)
    env.reset(seed=0)
    config = np.array(task_variation("box-close", 0))
    config[3:5] = config[0:2]
    env.reset_distribution = FixedReset(tuple(config))
    with pytest.raises(MidasError):
        env.reset()
    with pytest.raises(MidasError, match="reset"):
        env.step_chunk(np.zeros((10, 4)))
