"""Environment families by name, and the one way the layers above build an environment or read its shapes.

``env.family`` (``EnvConfig.family``, default ``metaworld``) picks the family; :func:`make_env` builds one of its
environments, :func:`env_spec` gives their shapes without building one, and :func:`check_env` checks that an
environment keeps the chunked-env protocol (``midas.envs.base``), for a family being added. A new benchmark
registers itself with :func:`register_family`.
"""

from __future__ import annotations

import dataclasses
import difflib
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


def find_task(name: str) -> tuple[EnvFamily, Any]:
    """The family whose tasks include ``name``, and the task (``door-lock``: Meta-World's; ``libero-10-3``:
    LIBERO's); a name no family has is refused in one sentence that says what each family's names look like."""
    found = []
    for family in FAMILIES.values():
        try:
            found.append((family, family.get_task(name)))
        except MidasError:
            continue
    if len(found) == 1:
        return found[0]
    if found:
        raise MidasError(f"Task {name!r} is a task of several environment families ({[f.name for f, _ in found]}):"
                         " expected a name only one family has.")
    words = [f.task_words or f"a task of the {f.name} family" for f in FAMILIES.values()]
    names = sorted({task for f in FAMILIES.values() for tasks in f.splits.values() for task in tasks})
    close = difflib.get_close_matches(name.strip(), names, n=3, cutoff=0.6)
    hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
    raise MidasError(f"Unknown task {name!r}: expected {' or '.join(words)}{hint}.")


def resolve_tasks(spec: str) -> list[str]:
    """A split of any family (``ML45-test``, ``LIBERO-10``), or a comma-separated list of task names and splits
    (``LIBERO-Object,LIBERO-Spatial``), as the tasks' names, each once, in the order given."""
    for family in FAMILIES.values():
        if spec in family.splits:
            return list(family.splits[spec])
    names = [part for part in (p.strip() for p in spec.split(",")) if part]
    if not names:
        splits = [split for family in FAMILIES.values() for split in family.splits]
        raise MidasError(f"Empty task list {spec!r}: expected a split ({', '.join(splits)}) or comma-separated task"
                         " names.")
    tasks: list[str] = []
    for name in names:
        split = next((f.splits[name] for f in FAMILIES.values() if name in f.splits), None)
        tasks += list(split) if split is not None else [find_task(name)[1].name]
    return list(dict.fromkeys(tasks))


def tasks_family(tasks: list[str]) -> EnvFamily:
    """The one family all of ``tasks`` belong to (what a multi-task generalist is trained on); tasks of several
    families are refused in one sentence."""
    families = {}
    for task in tasks:
        family = find_task(task)[0]
        families.setdefault(family.name, (family, task))
    if len(families) != 1:
        examples = ", ".join(f"{task!r} ({name})" for name, (_, task) in families.items())
        raise MidasError(f"The tasks mix environment families ({examples}): expected tasks of one family, whose"
                         " states the generalist reads.")
    return next(iter(families.values()))[0]


def with_task_family(config: EnvConfig, task: str, family_given: bool = False) -> EnvConfig:
    """``config`` with ``family`` set to ``task``'s (the task name picks the family); with ``family_given`` (the
    user set ``env.family``), a family other than the task's is refused."""
    family, _ = find_task(task)
    if family_given and config.family != family.name:
        raise MidasError(f"env.family is {config.family!r} but {task!r} is a task of the {family.name!r} family:"
                         f" expected env.family={family.name} or none (the task picks its family).")
    return dataclasses.replace(config, family=family.name)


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
