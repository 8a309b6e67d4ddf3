"""The algorithms ``stage2.algorithm`` names, each an agent on the shared Stage II loop (``midas.algos.online``).

``make_agent`` builds the one a config names; ``AGENT_SECTIONS`` says which config section holds its update settings
(a Stage II policy folder stores that section, ``midas.algos.stage2_policy``).
"""

from __future__ import annotations

from midas.algos.agent import Agent
from midas.algos.dice_rl import DiceRLAgent
from midas.algos.dsrl import DSRLAgent
from midas.algos.residual import ResidualAgent
from midas.envs.registry import env_spec
from midas.errors import MidasError

AGENT_SECTIONS = {"midas": "stage2", "dice-rl": "dice_rl", "dsrl": "dsrl"}
"""Each algorithm of ``stage2.algorithm`` and the config section that holds its update settings."""


def proprio_state(config) -> slice | None:
    """The environment's proprioceptive part of the state (``EnvSpec.proprio``) that follows the embedding in the
    learners' state with ``stage2.proprio_state``, or None without it."""
    return env_spec(config.env).proprio_state if config.stage2.proprio_state else None


def proprio_dim(config) -> int:
    """How many proprioceptive values follow the embedding in the learners' state (0 without ``proprio_state``)."""
    return env_spec(config.env).proprio_dim if config.stage2.proprio_state else 0


def make_agent(config, embed_dim: int, chunk_shape: tuple[int, int]) -> Agent:
    """The agent that ``config.stage2.algorithm`` names, on pi_base^K's ``embed_dim``-d embedding (and the
    proprioceptive state when ``stage2.proprio_state`` is on)."""
    name, proprio = config.stage2.algorithm, proprio_dim(config)
    if name == "midas":
        return ResidualAgent(embed_dim + proprio, chunk_shape, config.stage2, config.env.gamma, proprio)
    if name == "dice-rl":
        return DiceRLAgent(embed_dim + proprio, chunk_shape, config.dice_rl, proprio)
    if name == "dsrl":
        return DSRLAgent(embed_dim + proprio, chunk_shape, config.dsrl, proprio)
    raise MidasError(f"stage2.algorithm is {name!r}: expected one of {', '.join(map(repr, AGENT_SECTIONS))}.")
