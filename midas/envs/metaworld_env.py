"""The chunked MDP over a Meta-World v3 task (paper appendix "Action chunking").

One MDP action is a chunk of C primitive actions executed open-loop. Reward is sparse: -1 for every chunk, 0 for the
chunk that reaches success. Success ends the episode (``terminated``); reaching the primitive-step limit without success
ends it too (``truncated``, through which TD targets keep bootstrapping). Every transition reports its discount
``gamma ** steps`` with ``steps`` the primitive actions actually executed (fewer than C when success or the limit comes
mid-chunk).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from midas.config import EnvConfig
from midas.envs.base import EnvFamily, EnvSpec, check_chunk, execute_chunk
from midas.envs.resets import ResetDistribution, parse_reset, task_variation
from midas.envs.tasks import SPLITS, TaskSpec, get_task
from midas.errors import MidasError

STATE_DIM = 39
ACTION_DIM = 4
# The robot's proprioceptive part of the 39-d observation: hand position (x, y, z) and gripper opening.
PROPRIO_STATE = slice(0, 4)
# The 39-d observation (Meta-World's layout): each object is position + quaternion; the previous frame repeats 0-18.
STATE_PARTS = (("hand", 0, 3), ("gripper", 3, 4), ("object_1", 4, 11), ("object_2", 11, 18),
               ("previous_frame", 18, 36), ("goal", 36, 39))
MAX_RESET_DRAWS = 200
# Settling check after a reset: simulate this many physics steps and require the objects to move as in the task's
# canonical scene, within the tolerance. Measured over 20 full resets of each of the 50 tasks: valid scenes drift
# like the canonical one to within 0.1 mm; the few rejected ones slide 1-2 cm (an object on a bin or box edge).
SETTLE_PHYSICS_STEPS = 50
SETTLE_TOLERANCE_M = 0.01


class _InvalidConfiguration(Exception):
    """Raised inside a reset when a configuration cannot give a valid scene."""


def make_raw_metaworld_env(task: TaskSpec, seed: int = 0):
    """Meta-World's goal-observable environment class for ``task``, built once (about 0.2 s)."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    env_cls = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task.metaworld_name}-goal-observable"]
    return env_cls(seed=seed)


class ChunkedMetaWorldEnv:
    """A Meta-World task as a chunked MDP with sparse reward and a language instruction.

    ``reset(seed=...)`` returns ``(obs, info)`` with ``obs = {"state": float32[39], "instruction": str}``;
    ``step_chunk(chunk[C, 4])`` returns ``(obs, reward, terminated, truncated, info)``. The same seed gives the same
    sequence of initial configurations on later resets without a seed.
    """

    def __init__(
        self,
        task: str,
        reset: ResetDistribution | str = "full",
        config: EnvConfig | None = None,
        instruction: str | None = None,
        seed: int = 0,
    ):
        self.task = get_task(task)
        self.config = config or EnvConfig()
        if self.config.chunk_size <= 0 or self.config.max_episode_steps <= 0:
            raise MidasError(
                f"Bad env config (chunk_size={self.config.chunk_size}, max_episode_steps={self.config.max_episode_steps}):"
                " expected positive integers."
            )
        self.reset_distribution = parse_reset(reset, self.task.name) if isinstance(reset, str) else reset
        self.instruction = instruction or self.task.instruction
        self.raw = make_raw_metaworld_env(self.task, seed=seed)
        self.raw.max_path_length = self.config.max_episode_steps
        self._guard_configuration_redraws()
        self._rng = np.random.default_rng(seed)
        self._steps = 0
        self._done = True
        self.last_config: np.ndarray | None = None
        self._reference_drift: np.ndarray | None = None

    # -- properties -------------------------------------------------------------------------------------------------
    @property
    def spec(self) -> EnvSpec:
        return metaworld_spec(self.config)

    @property
    def task_name(self) -> str:
        return self.task.name

    @property
    def chunk_shape(self) -> tuple[int, int]:
        """Shape of one MDP action: ``(C, A)``."""
        return (self.config.chunk_size, ACTION_DIM)

    @property
    def state_dim(self) -> int:
        return STATE_DIM

    @property
    def steps(self) -> int:
        """Primitive steps taken in the current episode."""
        return self._steps

    # -- reset ------------------------------------------------------------------------------------------------------
    def _guard_configuration_redraws(self) -> None:
        """Make Meta-World's separation loops fail fast instead of hanging.

        Several tasks' ``reset_model`` re-draw the configuration ``while`` object and goal are too close; with a frozen
        configuration that loop never ends. A second draw within one ``reset_model`` call is therefore a rejection.
        """
        raw = self.raw
        draw = raw._get_state_rand_vec
        reset_model = raw.reset_model
        draws = [0]

        def guarded_draw():
            draws[0] += 1
            if draws[0] > 1:
                raise _InvalidConfiguration("object and goal too close for this task")
            return draw()

        def guarded_reset_model():
            draws[0] = 0
            return reset_model()

        raw._get_state_rand_vec = guarded_draw
        raw.reset_model = guarded_reset_model

    def _object_positions(self) -> np.ndarray:
        return np.asarray(self.raw._get_pos_objects(), dtype=np.float64).copy()

    def _settling_drift(self) -> np.ndarray:
        """Object displacement over a short simulation from the current state, which is restored afterwards."""
        model, data = self.raw.model, self.raw.data
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        saved = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, data, saved, spec)
        before = self._object_positions()
        for _ in range(SETTLE_PHYSICS_STEPS):
            mujoco.mj_step(model, data)
        drift = self._object_positions() - before
        mujoco.mj_setState(model, data, saved, spec)
        mujoco.mj_forward(model, data)
        return drift

    def _scene_settles(self) -> bool:
        """Whether the objects move as they do in the task's canonical scene (variation 0) while settling.

        Some tasks move by design after a reset (box-close drops its lid, door-close swings its door), so the check
        compares against the canonical scene's drift rather than against zero. Interpenetrating, unsupported or
        toppling objects drift differently and are rejected.
        """
        drift = self._settling_drift()
        return bool(np.all(np.isfinite(drift)) and np.max(np.abs(drift - self._reference_drift)) < SETTLE_TOLERANCE_M)

    def _raw_reset_to(self, config: np.ndarray) -> np.ndarray:
        """Reset the raw env with ``config`` frozen as its configuration; may raise _InvalidConfiguration."""
        self.raw._freeze_rand_vec = True
        self.raw._last_rand_vec = config.copy()
        state, _ = self.raw.reset()
        return state

    def _try_configuration(self, config: np.ndarray) -> np.ndarray | None:
        """Reset the raw env to ``config``; return the observation, or None if the scene is invalid."""
        if self._reference_drift is None:  # measured once, before the first configuration is applied
            self._raw_reset_to(np.asarray(task_variation(self.task.name, 0), dtype=np.float64))
            self._reference_drift = self._settling_drift()
        try:
            state = self._raw_reset_to(config)
        except _InvalidConfiguration:
            return None
        if not np.all(np.isfinite(state)) or not self._scene_settles():
            return None
        return state

    def reset(self, seed: int | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode from a configuration drawn from the reset distribution (validated, re-drawn if invalid)."""
        self._done = True  # a failed reset leaves no episode to step
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self.raw.seed(seed)
        space = self.raw._random_reset_space
        low, high = np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)
        dist = self.reset_distribution
        for draw in range(1, MAX_RESET_DRAWS + 1):
            config = np.asarray(dist.sample(low, high, self._rng), dtype=np.float64)
            if config.shape != low.shape:
                raise MidasError(
                    f"Reset configuration for {self.task.name} has {config.size} values: expected {low.size}."
                )
            state = self._try_configuration(config)
            if state is not None:
                break
            if not dist.retry_on_invalid:
                raise MidasError(f"Fixed configuration {list(np.round(config, 4))} gives an invalid {self.task.name} scene:"
                                 " expected one where objects settle and object and goal are apart.")
        else:
            raise MidasError(f"No valid {self.task.name} scene in {MAX_RESET_DRAWS} draws from {dist.describe()['kind']}"
                             " resets: expected a distribution that reaches valid configurations.")
        self._steps = 0
        self._done = False
        self.last_config = config
        return self._obs(state), {"config": config.copy(), "reset_draws": draw}

    # -- step -------------------------------------------------------------------------------------------------------
    def _obs(self, state: np.ndarray) -> dict[str, Any]:
        return {"state": state.astype(np.float32), "instruction": self.instruction}

    def check_chunk(self, chunk: Any) -> np.ndarray:
        """Validate an action chunk: shape ``(C, 4)``, finite values. Values outside [-1, 1] are clipped, as Meta-World does."""
        return check_chunk(chunk, self.chunk_shape)

    def step_primitive(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """One primitive Meta-World step (no validation: the hot path of ``step_chunk`` and of scripted experts)."""
        state, _, _, _, info = self.raw.step(action)
        self._steps += 1
        return state, bool(info["success"])

    def step_chunk(self, chunk: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Execute a chunk open-loop, stopping at success or at the step limit.

        ``info`` holds ``success``, ``steps`` (primitive actions executed), ``discount`` (gamma ** steps) and the
        per-step ``step_states`` [steps, 39], ``step_actions`` [steps, 4] and ``step_success`` [steps].
        """
        if self._done:
            raise MidasError("step_chunk() called on a finished or never-started episode: expected reset() first.")
        actions = self.check_chunk(chunk)
        reward, terminated, truncated, info = execute_chunk(self, actions)
        self._done = terminated or truncated
        return self._obs(info["step_states"][-1]), reward, terminated, truncated, info

    def close(self) -> None:
        self.raw.close()


def metaworld_spec(config: EnvConfig) -> EnvSpec:
    """Meta-World's shapes: the 39-d goal-observable state, 4-d actions (hand xyz, gripper), chunks of C."""
    return EnvSpec("metaworld", STATE_DIM, ACTION_DIM, config.chunk_size, (PROPRIO_STATE.start, PROPRIO_STATE.stop),
                   parts=STATE_PARTS)


METAWORLD = EnvFamily("metaworld", make=ChunkedMetaWorldEnv, spec=metaworld_spec, get_task=get_task,
                      parse_reset=parse_reset, splits=SPLITS,
                      task_words="a Meta-World v3 task (door-lock, ...: `midas envs` lists the 50)",
                      demo_reset="near:0.02", title="Meta-World",
                      robot_type="sawyer", fps=80, dataset_env="metaworld-v3")  # 80 Hz: frame_skip 5 x 2.5 ms
"""Meta-World v3 as the first environment family (``midas.envs.registry``)."""
