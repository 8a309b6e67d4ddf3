"""Chunked-MDP environments by family (Meta-World v3 the first), reset distributions, task metadata and scripted
experts. The layers above build environments with ``make_env`` and read shapes with ``env_spec``.

Importing this package registers the gymnasium ids ``midas/<task>-v3`` (``gymnasium.make("midas/door-lock-v3")``).
"""

from midas.envs.base import ChunkedEnv, EnvFamily, EnvSpec
from midas.envs.gym_env import ChunkedMetaWorldGymEnv, env_id, make_vector_env, register_envs
from midas.envs.metaworld_env import ChunkedMetaWorldEnv
from midas.envs.registry import FAMILIES, check_env, env_spec, get_family, make_env, register_family
from midas.envs.resets import FixedReset, FullReset, NearReset, parse_reset
from midas.envs.tasks import SPLITS, TASKS, get_task, resolve_tasks

register_envs()

__all__ = ["FAMILIES", "ChunkedEnv", "ChunkedMetaWorldEnv", "ChunkedMetaWorldGymEnv", "EnvFamily", "EnvSpec", "FixedReset",
           "FullReset", "NearReset", "SPLITS", "TASKS", "check_env", "env_id", "env_spec", "get_family", "get_task",
           "make_env", "make_vector_env", "parse_reset", "register_family", "resolve_tasks"]
