"""Chunked-MDP environments (Meta-World v3), reset distributions, task metadata and scripted experts."""

from midas.envs.metaworld_env import ChunkedMetaWorldEnv
from midas.envs.resets import FixedReset, FullReset, NearReset, parse_reset
from midas.envs.tasks import SPLITS, TASKS, get_task, resolve_tasks

__all__ = ["ChunkedMetaWorldEnv", "FixedReset", "FullReset", "NearReset", "SPLITS", "TASKS", "get_task", "parse_reset",
           "resolve_tasks"]
