"""Chunked-MDP environments (Meta-World v3), reset distributions, task metadata and scripted experts.

Importing this package registers the gymnasium ids ``midas/<task>-v3`` (``gymnasium.make("midas/door-lock-v3")``).
"""

from midas.envs.gym_env import ChunkedMetaWorldGymEnv, env_id, make_vector_env, register_envs
from midas.envs.metaworld_env import ChunkedMetaWorldEnv
from midas.envs.resets import FixedReset, FullReset, NearReset, parse_reset
from midas.envs.tasks import SPLITS, TASKS, get_task, resolve_tasks

register_envs()

__all__ = ["ChunkedMetaWorldEnv", "ChunkedMetaWorldGymEnv", "FixedReset", "FullReset", "NearReset", "SPLITS", "TASKS",
           "env_id", "get_task", "make_vector_env", "parse_reset", "resolve_tasks"]
