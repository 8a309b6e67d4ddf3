"""Environment families: the registry, the chunked-env protocol and its checker, and a second family running
through the harness (evaluation) without any Meta-World module involved."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from midas.config import EnvConfig
from midas.envs import ChunkedMetaWorldEnv, EnvFamily, EnvSpec, check_env, env_spec, get_family, make_env
from midas.envs import registry
from midas.errors import MidasError
from midas.evaluation import evaluate


class LineEnv:
    """A toy family's env: a point on a line pushed by the first action value; success past +1 (3-d state, 2-d
    actions, the hand is the first state value)."""

    def __init__(self, task, reset, config, instruction=None, seed=0, state_dim=3):
        self.config, self.task_name = config, task
        self.instruction = instruction or f"push the point {task}"
        self.reset_distribution = reset if hasattr(reset, "describe") else line_reset(reset)
        self.spec = line_spec(config)
        self.steps, self._rng, self._state_dim = 0, np.random.default_rng(seed), state_dim

    def reset(self, seed=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.x, self.steps = float(self._rng.uniform(-0.5, 0)), 0
        return self._obs(), {"config": np.array([self.x])}

    def _obs(self):
        return {"state": np.full(self._state_dim, self.x, np.float32), "instruction": self.instruction}

    def step_chunk(self, chunk):
        states, actions, success = [], [], False
        for action in np.clip(np.asarray(chunk, np.float32), -1, 1):
            self.x += 0.1 * float(action[0])
            self.steps += 1
            states.append(self._obs()["state"])
            actions.append(action)
            success = self.x > 1
            if success or self.steps >= self.config.max_episode_steps:
                break
        n = len(states)
        info = {"success": success, "steps": n, "discount": self.config.gamma ** n, "step_states": np.stack(states),
                "step_actions": np.stack(actions), "step_success": np.array([False] * (n - 1) + [success])}
        truncated = not success and self.steps >= self.config.max_episode_steps
        return self._obs(), 0.0 if success else -1.0, success, truncated, info

    def close(self):
        pass


def line_reset(spec, task=None):
    return SimpleNamespace(describe=lambda: {"kind": spec})


def line_spec(config):
    return EnvSpec("line", state_dim=3, action_dim=2, chunk_size=config.chunk_size, proprio=(0, 1))


LINE = EnvFamily("line", make=LineEnv, spec=line_spec, get_task=lambda name: SimpleNamespace(name=name),
                 parse_reset=line_reset)


@pytest.fixture
def line_family(monkeypatch):
    monkeypatch.setitem(registry.FAMILIES, "line", LINE)
    return EnvConfig(chunk_size=5, max_episode_steps=40, family="line")


def test_metaworld_is_the_default_family_and_its_envs_keep_the_protocol():
    spec = env_spec(EnvConfig(chunk_size=7))
    assert (spec.family, spec.state_dim, spec.action_dim, spec.chunk_shape) == ("metaworld", 39, 4, (7, 4))
    assert spec.proprio_state == slice(0, 4) and spec.proprio_dim == 4
    env = make_env("door-unlock", "fixed", EnvConfig(chunk_size=7), seed=0)
    assert isinstance(env, ChunkedMetaWorldEnv) and env.spec == spec and env.task_name == "door-unlock"
    check_env(env)


def test_an_unknown_family_is_one_sentence():
    with pytest.raises(MidasError, match=r"^env.family is 'robocasa': expected one of \['libero', 'metaworld'\] \(the"
                                         r" registered environment families\)\.$"):
        get_family(EnvConfig(family="robocasa"))


def test_a_registered_family_runs_through_the_evaluation(line_family):
    check_env(make_env("right", "any", line_family))

    class PushRight:
        noise_shape, chunk_size = (5, 2), 5

        def sample(self, obs, noise):
            return torch.ones(len(obs["state"]), *self.noise_shape)

    record = []
    result = evaluate(PushRight(), "right", 3, "any", seed=0, env_config=line_family, quiet=True, record=record)
    assert result.success_rate == 1.0 and all(11 <= n <= 15 for n in result.lengths)
    assert [ep.task for ep in record] == ["right"] * 3 and record[0].states.shape[1] == 3
    with pytest.raises(MidasError, match=r"expected \(5, 2\) for this environment"):
        evaluate(SimpleNamespace(noise_shape=(10, 4)), "right", 1, "any", env_config=line_family)


@pytest.mark.parametrize("fault, message", [
    (dict(state_dim=4), r"observation state is float32\[4\]: expected float32\[3\] \(the family's state_dim\)\."),
])
def test_the_checker_names_what_breaks_the_protocol(line_family, fault, message):
    env = LineEnv("right", "any", line_family, **fault)
    with pytest.raises(MidasError, match=message):
        check_env(env)


def test_the_checker_refuses_a_wrong_reward_and_missing_info(line_family):
    env = LineEnv("right", "any", line_family)
    step = env.step_chunk
    env.step_chunk = lambda chunk: (*step(chunk)[:4], {"success": False})
    with pytest.raises(MidasError, match=r"info lacks \['steps', 'discount', 'step_states'"):
        check_env(env)
    env.step_chunk = lambda chunk: (step(chunk)[0], 1.0, *step(chunk)[2:])
    with pytest.raises(MidasError, match=r"reward is 1.0 with terminated=False"):
        check_env(env)


def test_the_learners_proprioceptive_state_is_the_familys(line_family):
    from midas.algos.algorithms import proprio_dim, proprio_state
    from midas.config import get_preset

    config = dataclasses.replace(get_preset("cpu"), env=line_family)
    config = dataclasses.replace(config, stage2=dataclasses.replace(config.stage2, proprio_state=True))
    assert proprio_state(config) == slice(0, 1) and proprio_dim(config) == 1


# -- the task name picks the family -----------------------------------------------------------------------------------
def test_a_task_name_picks_its_family():
    assert [registry.find_task(name)[0].name for name in ("door-lock", "door-lock-v3", "libero-10-3",
                                                          "KITCHEN_SCENE8_put_both_moka_pots_on_the_stove")] == [
        "metaworld", "metaworld", "libero", "libero"]
    assert registry.find_task("KITCHEN_SCENE8_put_both_moka_pots_on_the_stove")[1].name == "libero-10-8"
    assert registry.resolve_tasks("ML45-test")[0] == "bin-picking"
    assert registry.resolve_tasks("LIBERO-10") == [f"libero-10-{i}" for i in range(10)]
    assert registry.resolve_tasks("door-lock, libero-object-2") == ["door-lock", "libero-object-2"]


def test_a_name_no_family_has_is_one_sentence_naming_every_family():
    with pytest.raises(MidasError) as error:
        registry.find_task("libero-10-12")
    message = str(error.value)
    assert message.startswith("Unknown task 'libero-10-12': expected a Meta-World v3 task") and "libero-10-9" in message
    assert "(did you mean 'libero-10-2', 'libero-10-1'" in message and ". " not in message and message.endswith(".")
    with pytest.raises(MidasError, match=r"^Unknown task 'door-lok'.*did you mean 'door-lock'"):
        registry.resolve_tasks("door-lock,door-lok")


def test_the_config_takes_the_tasks_family_and_refuses_another_given_one():
    assert registry.with_task_family(EnvConfig(), "libero-10-0").family == "libero"
    assert registry.with_task_family(EnvConfig(family="libero"), "door-lock").family == "metaworld"  # not given
    assert registry.with_task_family(EnvConfig(family="libero"), "libero-10-0", family_given=True).family == "libero"
    with pytest.raises(MidasError, match=r"^env.family is 'metaworld' but 'libero-10-0' is a task of the 'libero'"):
        registry.with_task_family(EnvConfig(), "libero-10-0", family_given=True)


def test_the_policy_must_fit_the_tasks_family():
    from midas.inputs import check_fits

    check_fits("the policy", 114, (10, 7), "libero-10-0", env_spec(EnvConfig(family="libero")))
    check_fits("the policy", None, (10, 4), "door-lock", env_spec(EnvConfig()))
    with pytest.raises(MidasError) as error:
        check_fits("--base the shipped generalist", 39, (10, 4), "libero-10-0", env_spec(EnvConfig(family="libero")))
    assert str(error.value) == ("--base the shipped generalist takes 39-d states and makes chunks of shape (10, 4):"
                                " expected 114-d states and chunks of shape (10, 7) for 'libero-10-0', a task of the"
                                " libero family (a policy trained on that family's tasks).")
