"""The chunked MDP over a LIBERO task (LIBERO-Long, the paper's main benchmark, or a pretraining task of LIBERO-Object
and LIBERO-Spatial), with state observations and no cameras.

Same MDP as Meta-World's (``midas.envs.base``): one step is a chunk [C, 7] of LIBERO's OSC_POSE delta actions (dx, dy,
dz up to 0.05 m, droll, dpitch, dyaw up to 0.5 rad, gripper: -1 open, +1 close) executed open-loop; reward -1 per
chunk, 0 for the chunk in which LIBERO's ``check_success`` (the BDDL goal) first holds, which ends the episode; the
primitive-step limit (``env.max_episode_steps``, 500 as in the paper) truncates. Resets start from one of the task's
50 canonical init states (``midas.envs.libero_tasks``).

The state is float32[114], the same layout for every task (``STATE_PARTS``, exposed as ``EnvSpec.parts``):

====================  ========  ===========================================================================
part                  indices   what it holds
====================  ========  ===========================================================================
``eef_pos``           0-3       gripper site position (m, world frame)
``eef_rot6d``         3-9       gripper site orientation: the first two columns of its rotation matrix
``gripper``           9-11      the two finger joints' positions
``arm_joints``        11-18     the Panda's 7 joint angles
``object_k``          18+9k     slot k (0-9): body position (3) and rotation (first two matrix columns, 6)
``articulation``      108-114   positions of the scene's hinge and slide joints (stove knob, drawers, doors)
====================  ========  ===========================================================================

Rotations are 6-d (two matrix columns) because a quaternion's sign and an axis-angle near pi jump for the same pose,
and the top-down gripper sits near a rotation of pi. Which object fills which slot is fixed per task
(:attr:`ChunkedLiberoEnv.layout`): the BDDL file's objects of interest first, in its order, then its other objects,
then its other fixtures (the table excluded); unused slots and articulation entries are 0. The robot's part
(``EnvSpec.proprio``) is 0-18.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import time
from typing import Any

import numpy as np

from midas.config import EnvConfig
from midas.envs.base import EnvFamily, EnvSpec, check_chunk, execute_chunk
from midas.envs.libero_setup import INSTALL_HINT, missing, prepare_libero
from midas.envs.libero_tasks import SPLITS, TASK_WORDS, InitStateReset, LiberoTask, get_task, parse_reset
from midas.errors import MidasError, reason

ACTION_DIM = 7
PROPRIO_DIM = 18
OBJECT_SLOTS = 10  # LIBERO-Long's busiest scene has 8 movable objects
SLOT_DIM = 9
ARTICULATION_DIM = 6  # LIBERO-Long needs at most 3 (the cabinet's drawers); room for LIBERO-90's kitchens
STATE_DIM = PROPRIO_DIM + OBJECT_SLOTS * SLOT_DIM + ARTICULATION_DIM
STATE_PARTS = (("eef_pos", 0, 3), ("eef_rot6d", 3, 9), ("gripper", 9, 11), ("arm_joints", 11, 18),
               *((f"object_{k}", PROPRIO_DIM + SLOT_DIM * k, PROPRIO_DIM + SLOT_DIM * (k + 1))
                 for k in range(OBJECT_SLOTS)),
               ("articulation", STATE_DIM - ARTICULATION_DIM, STATE_DIM))
# LIBERO's evaluations let the scene settle after setting an init state (objects were saved slightly apart from
# their resting poses); these steps are part of the reset, not of the episode's 500.
SETTLE_STEPS = 10
SETTLE_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)  # hold still, gripper open
GRIP_SITE = "gripper0_grip_site"
_FREE_JOINT = 0  # mujoco.mjtJoint.mjJNT_FREE


def _import_libero():
    """LIBERO's modules, imported quietly after midas has written its config (so import never prompts)."""
    prepare_libero()
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)  # robosuite warns that it has no private macros file
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            from libero.libero import get_libero_path
            from libero.libero.envs.env_wrapper import ControlEnv
    except ImportError as error:
        raise MidasError(f"LIBERO cannot be imported ({reason(error)}): {INSTALL_HINT}.") from None
    return get_libero_path, ControlEnv


def _rot6d(matrices: np.ndarray) -> np.ndarray:
    """[N, 9] row-major rotation matrices -> [N, 6]: their first two columns."""
    m = matrices.reshape(-1, 3, 3)
    return np.concatenate([m[:, :, 0], m[:, :, 1]], axis=1)


class ChunkedLiberoEnv:
    """A LIBERO task as a chunked MDP with sparse reward, state observations and its BDDL instruction.

    ``reset(seed=...)`` returns ``(obs, info)`` with ``obs = {"state": float32[114], "instruction": str}`` and
    ``info["init_state"]`` the canonical init state used; ``step_chunk(chunk[C, 7])`` returns
    ``(obs, reward, terminated, truncated, info)``. The same seed gives the same sequence of initial scenes.
    """

    def __init__(self, task: str, reset: InitStateReset | str = "full", config: EnvConfig | None = None,
                 instruction: str | None = None, seed: int = 0):
        self.task: LiberoTask = get_task(task)
        self.config = config or EnvConfig(family="libero")
        if self.config.chunk_size <= 0 or self.config.max_episode_steps <= 0:
            raise MidasError(f"Bad env config (chunk_size={self.config.chunk_size}, max_episode_steps="
                             f"{self.config.max_episode_steps}): expected positive integers.")
        self.reset_distribution = parse_reset(reset, self.task.name) if isinstance(reset, str) else reset
        get_libero_path, ControlEnv = _import_libero()
        bddl = os.path.join(get_libero_path("bddl_files"), self.task.bddl_file)
        with contextlib.redirect_stdout(io.StringIO()):
            # No renderer at all: state observations only. Robosuite's own episode end is off (ignore_done); the
            # step limit is this class's. hard_reset=False keeps one MuJoCo model (a rebuild each reset costs ~1 s).
            self.raw = ControlEnv(bddl_file_name=bddl, use_camera_obs=False, has_renderer=False,
                                  has_offscreen_renderer=False, ignore_done=True, hard_reset=False,
                                  horizon=self.config.max_episode_steps + SETTLE_STEPS + 1)
        self.instruction = instruction or self.raw.language_instruction
        self.init_states = self._load_init_states(get_libero_path("init_states"))
        self._disable_observables()
        self._index_scene()
        self._rng = np.random.default_rng(seed)
        self._steps = 0
        self._done = True

    # -- properties -------------------------------------------------------------------------------------------------
    @property
    def spec(self) -> EnvSpec:
        return libero_spec(self.config)

    @property
    def task_name(self) -> str:
        return self.task.name

    @property
    def chunk_shape(self) -> tuple[int, int]:
        return (self.config.chunk_size, ACTION_DIM)

    @property
    def state_dim(self) -> int:
        return STATE_DIM

    @property
    def steps(self) -> int:
        """Primitive steps taken in the current episode (the settling steps of the reset excluded)."""
        return self._steps

    # -- set-up -----------------------------------------------------------------------------------------------------
    def _load_init_states(self, folder: str) -> np.ndarray:
        import torch  # LIBERO stores the init states as a torch-saved numpy array

        path = os.path.join(folder, self.task.init_states_file)
        states = np.asarray(torch.load(path, weights_only=False), dtype=np.float64)
        if states.ndim != 2 or len(states) < 1:
            raise MidasError(f"LIBERO's init states {path} hold an array of shape {states.shape}: expected [50, N].")
        return states

    def _disable_observables(self) -> None:
        """Robosuite computes every sensor after each step; the state is read from the simulator instead."""
        for name in list(self.raw.env._observables):
            self.raw.env.modify_observable(name, "enabled", False)
            self.raw.env.modify_observable(name, "active", False)

    def _index_scene(self) -> None:
        """Fix the task's slot order and the simulator indices the state is read from."""
        E = self.raw.env
        model = E.sim.model._model
        interest = list(E.obj_of_interest)
        objects = [n for n in E.objects_dict if n not in interest]
        fixtures = [n for n in E.fixtures_dict if n not in interest and "table" not in n]
        slots = [n for n in interest + objects + fixtures if n in E.obj_body_id]
        if len(slots) > OBJECT_SLOTS:
            raise MidasError(f"{self.task.name} has {len(slots)} objects and fixtures: the LIBERO state holds"
                             f" {OBJECT_SLOTS}.")
        joints = []  # (name, qpos address) of each slotted body's hinge and slide joints
        for name in slots:
            for joint in getattr(E.get_object(name), "joints", []):
                jid = model.joint(joint).id
                if model.jnt_type[jid] != _FREE_JOINT:
                    joints.append((joint, int(model.jnt_qposadr[jid])))
        if len(joints) > ARTICULATION_DIM:
            raise MidasError(f"{self.task.name} has {len(joints)} articulated joints: the LIBERO state holds"
                             f" {ARTICULATION_DIM}.")
        robot = E.robots[0]
        self._body_ids = np.array([E.obj_body_id[n] for n in slots], dtype=int)
        self._fixture_ids = np.array([E.obj_body_id[n] for n in slots if n in E.fixtures_dict], dtype=int)
        self._joint_qpos = np.array([adr for _, adr in joints], dtype=int)
        self._arm_qpos = np.asarray(robot._ref_joint_pos_indexes, dtype=int)
        self._finger_qpos = np.asarray(robot._ref_gripper_joint_pos_indexes, dtype=int)
        self._grip_site = model.site(GRIP_SITE).id
        self.layout = {**{f"object_{k}": name for k, name in enumerate(slots)},
                       "articulation": [name for name, _ in joints]}
        """What each slot of the state holds in this task: ``object_k`` -> LIBERO's object name, and the joint
        names of the articulation entries, in order."""

    # -- observation ------------------------------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        """The float32[114] state of the current simulator state (module docstring)."""
        d = self.raw.env.sim.data._data
        out = np.zeros(STATE_DIM, dtype=np.float64)
        out[0:3] = d.site_xpos[self._grip_site]
        out[3:9] = _rot6d(d.site_xmat[self._grip_site])[0]
        out[9:11] = d.qpos[self._finger_qpos]
        out[11:18] = d.qpos[self._arm_qpos]
        n = len(self._body_ids)
        slots = out[PROPRIO_DIM:PROPRIO_DIM + OBJECT_SLOTS * SLOT_DIM].reshape(OBJECT_SLOTS, SLOT_DIM)
        slots[:n, :3] = d.xpos[self._body_ids]
        slots[:n, 3:] = _rot6d(d.xmat[self._body_ids])
        start = STATE_DIM - ARTICULATION_DIM
        out[start:start + len(self._joint_qpos)] = d.qpos[self._joint_qpos]
        return out.astype(np.float32)

    def _obs(self, state: np.ndarray) -> dict[str, Any]:
        return {"state": state, "instruction": self.instruction}

    # -- reset ------------------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode from a canonical init state drawn from the reset distribution, then let it settle.

        LIBERO places its fixtures (stove, cabinet, ...) at each reset with numpy's global generator, within a few
        centimetres, and the init states do not hold them; that draw is seeded from this env's generator (and the
        global generator restored), so the same seed gives the same scenes. ``info["config"]`` is the init state
        followed by the fixtures' body positions and quaternions (7 values each, in slot order).
        """
        self._done = True
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        index = self.reset_distribution.sample_index(self._rng)
        placement_seed = int(self._rng.integers(2**32))
        saved = np.random.get_state()
        np.random.seed(placement_seed)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                self.raw.reset()
        finally:
            np.random.set_state(saved)
        self.raw.set_init_state(self.init_states[index])
        for _ in range(SETTLE_STEPS):
            self.raw.step(SETTLE_ACTION)
        self._steps = 0
        self._done = False
        model = self.raw.env.sim.model._model
        fixtures = np.concatenate([model.body_pos[self._fixture_ids], model.body_quat[self._fixture_ids]], axis=1)
        config = np.concatenate([self.init_states[index], fixtures.ravel()])
        return self._obs(self.state()), {"config": config, "init_state": index, "reset_draws": 1}

    # -- step -------------------------------------------------------------------------------------------------------
    def check_chunk(self, chunk: Any) -> np.ndarray:
        """Validate an action chunk: shape ``(C, 7)``, finite values; values outside [-1, 1] are clipped."""
        return check_chunk(chunk, self.chunk_shape)

    def step_primitive(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """One LIBERO step (a 20 Hz control step) and whether the task's goal holds after it."""
        self.raw.step(action)
        self._steps += 1
        return self.state(), bool(self.raw.check_success())

    def step_chunk(self, chunk: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Execute a chunk open-loop, stopping at success or at the step limit (``midas.envs.base.execute_chunk``)."""
        if self._done:
            raise MidasError("step_chunk() called on a finished or never-started episode: expected reset() first.")
        reward, terminated, truncated, info = execute_chunk(self, self.check_chunk(chunk))
        self._done = terminated or truncated
        return self._obs(info["step_states"][-1]), reward, terminated, truncated, info

    def goal_terms(self) -> dict[str, bool]:
        """Each conjunct of the task's BDDL goal, named like ``in(butter_1, basket_1_contain_region)``, and whether it
        holds in the current simulator state; the task succeeds when all of them hold (``check_success``)."""
        problem = self.raw.env
        return {f"{term[0]}({', '.join(term[1:])})": bool(problem._eval_predicate(term))
                for term in problem.parsed_problem["goal_state"]}

    def close(self) -> None:
        self.raw.close()


def libero_spec(config: EnvConfig) -> EnvSpec:
    """LIBERO's shapes: the 114-d state (``STATE_PARTS``), 7-d OSC_POSE actions, chunks of C."""
    return EnvSpec("libero", STATE_DIM, ACTION_DIM, config.chunk_size, (0, PROPRIO_DIM), parts=STATE_PARTS)


LIBERO = EnvFamily("libero", make=ChunkedLiberoEnv, spec=libero_spec, get_task=get_task, parse_reset=parse_reset,
                   splits=SPLITS, task_words=TASK_WORDS, title="LIBERO", extra="libero", missing=missing,
                   robot_type="panda", fps=20, dataset_env="libero")  # 20 Hz control
"""LIBERO (LIBERO-Long, LIBERO-Object, LIBERO-Spatial) as an environment family (``midas.envs.registry``; a LIBERO
task's name picks it)."""


def smoke_test(task: str = "libero-10-0") -> None:
    """Build one environment, reset it and step one chunk; print what it saw (``scripts/setup_libero.sh``'s check)."""
    start = time.perf_counter()
    env = ChunkedLiberoEnv(task, seed=0)
    obs, info = env.reset(seed=0)
    env.step_chunk(np.zeros(env.spec.chunk_shape))
    print(f"libero check: {env.task_name} ({env.instruction!r}) from init state {info['init_state']}: state"
          f" {obs['state'].shape}, chunks {env.spec.chunk_shape}, {time.perf_counter() - start:.1f} s")
    env.close()
