"""Environment families by name, and the one way the layers above build an environment or read its shapes.

``env.family`` (``EnvConfig.family``, default ``metaworld``) picks the family; :func:`make_env` builds one of its
environments, :func:`env_spec` gives their shapes without building one, and :func:`check_env` checks that an
environment keeps the chunked-env protocol (``midas.envs.base``), for a family being added. A new benchmark
registers itself with :func:`register_family`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from midas.config import EnvConfig
from midas.envs.base import ChunkedEnv, EnvFamily, EnvSpec
from midas.envs.libero_env import LIBERO
from midas.envs.metaworld_env import METAWORLD
from midas.errors import MidasError

FAMILIES: dict[str, EnvFamily] = {METAWORLD.name: METAWORLD, LIBERO.name: LIBERO}
"""Family name -> its :class:`EnvFamily`."""


def register_family(family: EnvFamily) -> None:
    """Make ``env.family=<family.name>`` build ``family``'s environments."""
    FAMILIES[family.name] = family


def get_family(config: EnvConfig | str | None = None) -> EnvFamily:
    """The family a config (or a name) names; the default config's is Meta-World."""
    name = (config or EnvConfig()).family if not isinstance(config, str) else config
    if name not in FAMILIES:
        raise MidasError(f"env.family is {name!r}: expected one of {sorted(FAMILIES)} (the registered environment"
                         " families).")
    return FAMILIES[name]


def env_spec(config: EnvConfig | None = None) -> EnvSpec:
    """The shapes of the environments ``config`` describes (state, action, chunk, proprioceptive part)."""
    config = config or EnvConfig()
    return get_family(config).spec(config)


def make_env(task: str, reset: Any = "full", config: EnvConfig | None = None, instruction: str | None = None,
             seed: int = 0) -> ChunkedEnv:
    """One environment of ``task`` in the family of ``config`` (a reset distribution of the family, or its spec)."""
    config = config or EnvConfig()
    return get_family(config).make(task, reset, config, instruction=instruction, seed=seed)


def check_env(env: ChunkedEnv, seed: int = 0) -> None:
    """Refuse, with one sentence per fault, an environment that breaks the protocol: observation keys, dtype and
    shape, the reset's configuration, one chunk's step tuple and its info (runs one reset and one zero chunk)."""
    spec = env.spec
    obs, info = env.reset(seed=seed)
    _check_obs(obs, spec, "reset")
    if not isinstance(info.get("config"), np.ndarray):
        raise MidasError("reset() info has no 'config' array: expected the initial configuration as a float vector.")
    out = env.step_chunk(np.zeros(spec.chunk_shape, dtype=np.float32))
    if not (isinstance(out, tuple) and len(out) == 5):
        raise MidasError("step_chunk() returned something other than (obs, reward, terminated, truncated, info).")
    obs, reward, terminated, truncated, info = out
    _check_obs(obs, spec, "step_chunk")
    if reward not in (0.0, -1.0) or (reward == 0.0) != bool(terminated):
        raise MidasError(f"step_chunk() reward is {reward!r} with terminated={terminated!r}: expected -1, or 0 exactly"
                         " for the chunk that succeeds (terminated).")
    missing = [k for k in ("success", "steps", "discount", "step_states", "step_actions", "step_success")
               if k not in info]
    if missing:
        raise MidasError(f"step_chunk() info lacks {missing}: expected the keys of the chunked-env protocol.")
    steps = info["steps"]
    if not 1 <= steps <= spec.chunk_size or bool(info["success"]) != bool(terminated):
        raise MidasError(f"step_chunk() info says {steps} steps and success={info['success']!r}: expected 1 to"
                         f" {spec.chunk_size} steps and success equal to terminated.")
    for key, shape in (("step_states", (steps, spec.state_dim)), ("step_actions", (steps, spec.action_dim)),
                       ("step_success", (steps,))):
        if np.shape(info[key]) != shape:
            raise MidasError(f"step_chunk() info[{key!r}] has shape {np.shape(info[key])}: expected {shape}.")
    if env.steps != steps:
        raise MidasError(f"env.steps is {env.steps} after one chunk of {steps} steps: expected the episode's"
                         " primitive steps.")


def _check_obs(obs: Any, spec: EnvSpec, where: str) -> None:
    if not isinstance(obs, dict) or set(obs) != {"state", "instruction"}:
        raise MidasError(f"{where}() observation is {type(obs).__name__} with keys {sorted(obs or [])}: expected a"
                         " dict of 'state' and 'instruction'.")
    state = obs["state"]
    if not isinstance(state, np.ndarray) or state.dtype != np.float32 or state.shape != (spec.state_dim,):
        raise MidasError(f"{where}() observation state is {getattr(state, 'dtype', type(state).__name__)}"
                         f"{list(np.shape(state))}: expected float32[{spec.state_dim}] (the family's state_dim).")
    if not isinstance(obs["instruction"], str) or not obs["instruction"]:
        raise MidasError(f"{where}() observation instruction is {obs['instruction']!r}: expected the task's text.")
