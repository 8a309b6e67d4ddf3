"""The chunked Meta-World MDP as a gymnasium environment, registered as ``midas/<task>-v3`` for all 50 tasks.

One gymnasium step is one chunk [C, 4], with the rewards, terminations and discounts of ``ChunkedMetaWorldEnv``
(which this class wraps). What changes is the shape of ``info``: ``ChunkedMetaWorldEnv`` reports the per-step data of
the primitive steps actually executed (fewer than C when success or the limit comes mid-chunk), which is what the
replay code wants; gymnasium's vector envs need every info entry to keep its shape, so here it is padded to C with a
mask. Vector envs should reset SAME_STEP (``make_vector_env``): with gymnasium's default NEXT_STEP, the step after an
episode's end executes no chunk and reports reward 0.0, which under these rewards would read as a success.
"""

from __future__ import annotations

import functools
import string
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from midas.config import EnvConfig
from midas.envs.metaworld_env import ACTION_DIM, STATE_DIM, ChunkedMetaWorldEnv
from midas.envs.resets import ResetDistribution
from midas.envs.tasks import TASKS, get_task
from midas.errors import MidasError

# Every state entry is a position in metres inside the workspace, a quaternion component or the gripper opening; ±10
# holds them all with a wide margin, and a finite bound lets gymnasium's checker flag a diverged simulation.
STATE_BOUND = 10.0
# Fixed for all tasks, so that every env has the same observation space (vector envs require it) and paraphrases and
# user instructions fit too; the 150 shipped instructions use lowercase letters, spaces and "'" and are at most 57 long.
INSTRUCTION_PUNCTUATION = " '-,.;:!?()"
INSTRUCTION_CHARSET = string.ascii_letters + string.digits + INSTRUCTION_PUNCTUATION
INSTRUCTION_MAX_LENGTH = 256
# The longest configuration (rand_vec) among the 50 tasks: object and goal xyz. 24 tasks have 3 values.
CONFIG_DIM = 6
DEFAULTS = EnvConfig()


def make_observation_space() -> spaces.Dict:
    """The observation space of every task (one new object per env: a space carries its own random generator)."""
    return spaces.Dict({
        "state": spaces.Box(-STATE_BOUND, STATE_BOUND, (STATE_DIM,), np.float32),
        "instruction": spaces.Text(INSTRUCTION_MAX_LENGTH, charset=INSTRUCTION_CHARSET),
    })


def env_id(task: str) -> str:
    """The gymnasium id of a task: ``midas/door-lock-v3``."""
    return f"midas/{get_task(task).metaworld_name}"


class ChunkedMetaWorldGymEnv(gym.Env):
    """A Meta-World task as a chunked MDP behind gymnasium's API (``gymnasium.make("midas/door-lock-v3")``).

    Action: float32 [C, 4] in [-1, 1] (values outside are clipped, as Meta-World does). Observation:
    ``{"state": float32[39], "instruction": str}``. Reward -1 per chunk, 0 on the chunk that reaches success;
    ``terminated`` is success, ``truncated`` the limit of ``max_primitive_steps``. Step ``info`` (fixed shapes):
    ``success``, ``steps`` (primitive actions executed), ``discount`` (gamma ** steps), ``step_states`` [C, 39],
    ``step_actions`` [C, 4], ``step_success`` [C] and ``step_valid`` [C] (True for the executed steps; the rest are
    zeros). Reset ``info``: ``config`` [6] (the configuration, zero-padded), ``config_size`` and ``reset_draws``.
    No rendering (``metadata["render_modes"]`` is empty).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        task: str,
        reset: ResetDistribution | str = "full",
        chunk_size: int = DEFAULTS.chunk_size,
        max_primitive_steps: int = DEFAULTS.max_episode_steps,
        gamma: float = DEFAULTS.gamma,
        instruction: str | None = None,
        seed: int = 0,
        render_mode: str | None = None,
    ):
        if render_mode is not None:
            raise MidasError(f"Render mode {render_mode!r} is not available: expected None (midas envs do not render).")
        self.observation_space = make_observation_space()
        if instruction is not None and not self.observation_space["instruction"].contains(instruction):
            raise MidasError(f"Instruction {instruction!r} does not fit the observation space: expected 1 to"
                             f" {INSTRUCTION_MAX_LENGTH} letters, digits or characters of {INSTRUCTION_PUNCTUATION!r}.")
        # Not named max_episode_steps: gymnasium.make takes that name itself (a TimeLimit counted in chunks).
        config = EnvConfig(chunk_size=chunk_size, max_episode_steps=max_primitive_steps, gamma=gamma)
        # The seed given here starts the stream of initial configurations, as in ChunkedMetaWorldEnv; reset(seed=)
        # restarts it.
        self.chunked_env = ChunkedMetaWorldEnv(task, reset, config, instruction=instruction, seed=seed)
        self.action_space = spaces.Box(-1.0, 1.0, (chunk_size, ACTION_DIM), np.float32)
        self.render_mode = None
        self._closed = False

    @property
    def task(self) -> str:
        return self.chunked_env.task.name

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``seed`` restarts the stream of initial configurations. No options are taken."""
        if options:
            raise MidasError(f"Reset options {sorted(options)} are not supported: expected none (choose the reset"
                             " distribution with gymnasium.make(..., reset=...)).")
        super().reset(seed=seed)
        obs, info = self.chunked_env.reset(seed=seed)
        assert info["config"].size <= CONFIG_DIM, f"{self.task} has a longer configuration than CONFIG_DIM"
        config = np.zeros(CONFIG_DIM, dtype=np.float64)
        config[: info["config"].size] = info["config"]
        return obs, {"config": config, "config_size": int(info["config"].size), "reset_draws": int(info["reset_draws"])}

    def step(self, action):
        """Execute one chunk open-loop; see the class docstring for what ``info`` holds."""
        obs, reward, terminated, truncated, info = self.chunked_env.step_chunk(action)
        c, steps = self.action_space.shape[0], info["steps"]
        padded = {"success": bool(info["success"]), "steps": int(steps), "discount": float(info["discount"])}
        for key, executed in (("step_states", info["step_states"]), ("step_actions", info["step_actions"]),
                              ("step_success", info["step_success"])):
            full = np.zeros((c, *executed.shape[1:]), dtype=executed.dtype)  # [C, ...]
            full[:steps] = executed
            padded[key] = full
        padded["step_valid"] = np.arange(c) < steps
        return obs, float(reward), bool(terminated), bool(truncated), padded

    def close(self) -> None:
        if not self._closed:  # gymnasium expects close() to be callable twice
            self._closed = True
            self.chunked_env.close()


def make_vector_env(tasks: Sequence[str], seed: int = 0, **env_kwargs: Any) -> SyncVectorEnv:
    """A SyncVectorEnv with one chunked env per task name (repeat a name for copies), resetting SAME_STEP.

    Copy i is built with seed ``seed + i``, so copies of one task start from different configurations. SAME_STEP
    autoreset: the step that ends an episode returns that chunk's reward (0 only on success) with the next episode's
    first observation; the ended chunk's observation and info are in ``info["final_obs"]`` and ``info["final_info"]``
    (mask ``info["_final_info"]``), and the reset's info is in ``info`` itself. ``env_kwargs`` go to every copy.
    """
    names = [get_task(t).name for t in tasks]  # a bad name fails here, before any env is built
    if not names:
        raise MidasError("Empty task list for a vector env: expected at least one task name.")
    fns = [functools.partial(ChunkedMetaWorldGymEnv, name, seed=seed + i, **env_kwargs) for i, name in enumerate(names)]
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)


def _make_vec_entry_point(task: str, num_envs: int = 1, **kwargs: Any) -> SyncVectorEnv:
    """What ``gymnasium.make_vec("midas/<task>-v3", num_envs=N)`` builds: N copies of the task, SAME_STEP."""
    return make_vector_env([task] * num_envs, **kwargs)


def register_envs() -> None:
    """Register ``midas/<task>-v3`` for every task (once; importing ``midas.envs`` calls it)."""
    for name in TASKS:
        if env_id(name) not in gym.registry:
            gym.register(
                env_id(name),
                entry_point="midas.envs.gym_env:ChunkedMetaWorldGymEnv",
                vector_entry_point="midas.envs.gym_env:_make_vec_entry_point",
                kwargs={"task": name},
            )
