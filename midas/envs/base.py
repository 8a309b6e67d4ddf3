"""What every environment family offers the layers above it: the chunked-env protocol, its spec, and the family record.

A family is a benchmark (Meta-World now, LIBERO later) whose tasks run as the chunked MDP: one step is a chunk [C, A]
of primitive actions executed open-loop, reward -1 per chunk and 0 for the chunk that reaches success, which ends the
episode (``terminated``); the step limit truncates. Observations are ``{"state": float32[state_dim], "instruction":
str}``. Everything above ``midas.envs`` reads shapes from :class:`EnvSpec` (and the policy), and builds environments
through the registry (``midas.envs.registry.make_env``), never from a family's constants or classes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from midas.config import EnvConfig
from midas.errors import MidasError


@dataclass(frozen=True)
class EnvSpec:
    """The shapes of a family's environments under an :class:`EnvConfig`."""

    family: str
    state_dim: int
    """``obs["state"]`` is float32[state_dim]."""
    action_dim: int
    """A primitive action's size A (values in [-1, 1])."""
    chunk_size: int
    """C: primitive actions per step (``EnvConfig.chunk_size``)."""
    proprio: tuple[int, int]
    """[start, stop) of the robot's proprioceptive part of the state (Meta-World: hand position and gripper)."""
    parts: tuple[tuple[str, int, int], ...] = ()
    """The state's layout as named [start, stop) ranges, the same for every task of the family (a family's module
    documents what each holds); empty where a family does not name them."""

    @property
    def chunk_shape(self) -> tuple[int, int]:
        """One MDP action: ``(C, A)``."""
        return (self.chunk_size, self.action_dim)

    @property
    def proprio_state(self) -> slice:
        return slice(*self.proprio)

    @property
    def proprio_dim(self) -> int:
        return self.proprio[1] - self.proprio[0]


class ChunkedEnv(Protocol):
    """One task of a family as the chunked MDP (``midas.envs.metaworld_env.ChunkedMetaWorldEnv`` is the first)."""

    spec: EnvSpec
    task_name: str
    instruction: str
    """The language instruction every observation carries."""
    reset_distribution: Any
    """Where episodes start; ``describe()`` gives the JSON stored with each episode."""
    steps: int
    """Primitive steps taken in the current episode."""

    def reset(self, seed: int | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """``(obs, info)``; ``info["config"]`` is the initial configuration (a float vector). A seed restarts the
        stream of initial configurations, so the same seed gives the same sequence on later resets."""
        ...

    def step_chunk(self, chunk: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Execute ``chunk [C, A]``: ``(obs, reward, terminated, truncated, info)``, terminated meaning success;
        ``info``: ``success``, ``steps`` (primitive actions executed), ``discount`` (gamma ** steps) and the per-step
        ``step_states [steps, state_dim]``, ``step_actions [steps, A]``, ``step_success [steps]``."""
        ...

    def close(self) -> None: ...


def check_chunk(chunk: Any, chunk_shape: tuple[int, int]) -> np.ndarray:
    """Validate an action chunk: shape ``chunk_shape`` (C, A), finite values; values outside [-1, 1] are clipped."""
    array = np.asarray(chunk, dtype=np.float64)
    if array.shape != chunk_shape:
        raise MidasError(f"Action chunk has shape {tuple(array.shape)}: expected {chunk_shape} (C, action dim).")
    if not np.all(np.isfinite(array)):
        raise MidasError("Action chunk contains NaN or infinite values: expected finite actions in [-1, 1].")
    return np.clip(array, -1.0, 1.0)


def execute_chunk(env: Any, actions: np.ndarray) -> tuple[float, bool, bool, dict[str, Any]]:
    """Run the validated ``actions [C, A]`` open-loop through ``env.step_primitive`` (``-> (state, success)``),
    stopping at the first success or at ``env.config.max_episode_steps``: ``(reward, terminated, truncated, info)``
    of the chunked MDP, ``info`` as :meth:`ChunkedEnv.step_chunk` describes it (its last state is the observation's)."""
    states, successes = [], []
    success = False
    for action in actions:
        state, success = env.step_primitive(action)
        states.append(state)
        successes.append(success)
        if success or env.steps >= env.config.max_episode_steps:
            break
    steps = len(states)
    truncated = not success and env.steps >= env.config.max_episode_steps
    info = {
        "success": success,
        "steps": steps,
        "discount": env.config.gamma**steps,
        "step_states": np.asarray(states, dtype=np.float32),
        "step_actions": actions[:steps].astype(np.float32),
        "step_success": np.asarray(successes, dtype=bool),
    }
    return (0.0 if success else -1.0), success, truncated, info


@dataclass(frozen=True)
class EnvFamily:
    """A benchmark registered by name (``midas.envs.registry``; ``env.family`` in the config picks it)."""

    name: str
    make: Callable[..., ChunkedEnv]
    """``make(task, reset, config, instruction=None, seed=0)``: one environment of ``task``."""
    spec: Callable[[EnvConfig], EnvSpec]
    """Its environments' shapes under a config, without building one."""
    get_task: Callable[[str], Any]
    """A task by name (with ``name`` and ``instruction``), refusing unknown names in one sentence."""
    parse_reset: Callable[[str, str], Any]
    """A command-line reset spec (``full``, ...) for a task, as a reset distribution of this family."""
    splits: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Named sets of its tasks (``ML45-test``, ``LIBERO-10``) that ``--tasks`` takes; together they hold every task,
    so that a misspelt name can be matched against them."""
    task_words: str = ""
    """Its task names in words, for the error that names no family's task (``a LIBERO task (libero-10-0 ...)``)."""
    demo_reset: str = "full"
    """The reset ``midas demos`` collects from when none is given."""
    title: str = ""
    """Its name in words for listings (``Meta-World``); default ``name``."""
    extra: str = ""
    """The optional midas extra that installs its simulator (``libero``); empty for one of the core install."""
    missing: Callable[[], str] = lambda: ""
    """What is missing here to build its environments, in words, found without importing the simulator (``midas
    envs`` says it); empty when it is installed."""
    robot_type: str | None = None
    """The robot, as a dataset's ``meta/info.json`` names it (``sawyer``, ``panda``)."""
    fps: int = 0
    """Primitive control steps per second, a dataset's ``fps``."""
    dataset_env: str = ""
    """The ``env`` label of a dataset's midas block (``metaworld-v3``); default ``name``."""

    @property
    def tasks(self) -> tuple[str, ...]:
        """Every task of the family, in the order its splits first list them."""
        return tuple(dict.fromkeys(task for members in self.splits.values() for task in members))
