"""Policy evaluation on the chunked MDP: success rate with a Wilson interval, episode lengths, JSON results.

Episodes run in lockstep over a few environment copies so that the policy samples one batch per chunk. Episode ``i``
resets with seed ``episode_seed(seed, i)`` and draws its flow noise from its own generator seeded the same way, so the
results do not depend on how many copies run at once.

With ``execute_steps`` set, only the first that many actions of each sampled chunk are executed before the policy is
queried again (a receding horizon, as Diffusion Policy's action horizon): a diagnostic of closed-loop reactivity for a
policy trained on whole chunks. The chunked MDP of training is unchanged.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from midas import stop
from midas.config import EnvConfig
from midas.data.episodes import Episode
from midas.envs.base import ChunkedEnv
from midas.envs.experts import episode_seed
from midas.envs.registry import env_spec, get_family, make_env
from midas.errors import MidasError

EVAL_SEED_OFFSET = 1000  # evaluation seed = run seed + 1000: never the resets a run trained on


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (well behaved at 0 % and 100 %)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass
class EvalResult:
    task: str
    instruction: str
    reset: dict[str, Any]
    seed: int
    episodes: int
    success_rate: float
    ci95: tuple[float, float]
    mean_length: float
    """Primitive steps per episode, all episodes (a failure counts the full limit)."""
    mean_success_length: float | None
    successes: list[bool] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def evaluate(policy, task: str, episodes: int = 50, reset: Any = "full", seed: int = 0,
             env_config: EnvConfig | None = None, instruction: str | None = None, num_envs: int = 10,
             quiet: bool = False, record: list[Episode] | None = None,
             execute_steps: int | None = None) -> EvalResult:
    """Run ``episodes`` episodes of ``policy`` (anything with ``sample(obs, noise)``) on ``task`` of the family
    ``env_config`` names, from ``reset`` (one of the family's reset distributions, or its spec).

    With ``record`` given, every episode is appended to it as an :class:`Episode` (source "rollout"), in episode order.
    With ``execute_steps`` given (1 to the chunk size), each sampled chunk is cut to its first ``execute_steps`` actions.
    """
    env_config = env_config or EnvConfig()
    family = get_family(env_config)
    spec = family.get_task(task)
    if episodes <= 0:
        raise MidasError(f"Number of evaluation episodes is {episodes}: expected a positive integer.")
    if not 0 <= seed < 2**32:
        raise MidasError(f"Evaluation seed is {seed}: expected an integer from 0 to 2**32 - 1.")
    reset = family.parse_reset(reset, spec.name) if isinstance(reset, str) else reset
    chunk_shape = env_spec(env_config).chunk_shape
    if tuple(policy.noise_shape) != chunk_shape:
        raise MidasError(f"The policy makes chunks of shape {tuple(policy.noise_shape)}: expected {chunk_shape} for"
                         " this environment.")
    executed = chunk_shape[0] if execute_steps is None else execute_steps
    if not 1 <= executed <= chunk_shape[0]:
        raise MidasError(f"Executed actions per chunk is {execute_steps}: expected an integer from 1 to the chunk size"
                         f" {chunk_shape[0]}.")
    if executed != chunk_shape[0]:
        env_config = replace(env_config, chunk_size=executed)  # the environment steps the cut chunk as its own
    started = time.time()
    envs = [make_env(spec.name, reset, env_config, instruction=instruction, seed=seed)
            for _ in range(min(num_envs, episodes))]
    successes = [False] * episodes
    lengths = [0] * episodes
    next_episode = 0
    slots: list[dict[str, Any] | None] = [None] * len(envs)

    def start(slot: int) -> None:
        nonlocal next_episode
        if next_episode >= episodes:
            slots[slot] = None
            return
        i, s = next_episode, episode_seed(seed, next_episode)
        next_episode += 1
        obs, info = envs[slot].reset(seed=s)
        slots[slot] = {"episode": i, "obs": obs, "noise": torch.Generator().manual_seed(s), "seed": s,
                       "config": info["config"], "states": [obs["state"]], "actions": [], "successes": []}

    recorded: dict[int, Episode] = {}
    for slot in range(len(envs)):
        start(slot)
    with tqdm(total=episodes, desc=f"eval {spec.name}", unit="ep", disable=quiet) as bar:
        while any(s is not None for s in slots):
            stop.check()  # a safe point (midas.stop): an evaluation cut short writes nothing
            active = [k for k, s in enumerate(slots) if s is not None]
            obs = {"state": torch.from_numpy(np.stack([slots[k]["obs"]["state"] for k in active])),
                   "instruction": [slots[k]["obs"]["instruction"] for k in active]}
            noise = torch.stack([torch.randn(policy.noise_shape, generator=slots[k]["noise"]) for k in active])
            chunks = policy.sample(obs, noise).detach().cpu().numpy()
            for k, chunk in zip(active, chunks[:, :executed]):
                next_obs, _, terminated, truncated, info = envs[k].step_chunk(chunk)
                slots[k]["obs"] = next_obs
                if record is not None:
                    slots[k]["states"].extend(info["step_states"])
                    slots[k]["actions"].extend(info["step_actions"])
                    slots[k]["successes"].extend(info["step_success"])
                if terminated or truncated:
                    i = slots[k]["episode"]
                    if record is not None:
                        recorded[i] = _episode(envs[k], slots[k])
                    successes[i], lengths[i] = bool(terminated), envs[k].steps
                    bar.update(1)
                    bar.set_postfix(success=f"{sum(successes)}/{bar.n}")
                    start(k)
    for env in envs:
        env.close()
    if record is not None:
        record.extend(recorded[i] for i in range(episodes))
    wins = sum(successes)
    success_lengths = [n for n, s in zip(lengths, successes) if s]
    return EvalResult(
        task=spec.name, instruction=envs[0].instruction, reset=reset.describe(), seed=seed, episodes=episodes,
        success_rate=wins / episodes, ci95=wilson_interval(wins, episodes), mean_length=float(np.mean(lengths)),
        mean_success_length=float(np.mean(success_lengths)) if success_lengths else None,
        successes=successes, lengths=lengths, seconds=round(time.time() - started, 2))


def _episode(env: ChunkedEnv, slot: dict[str, Any]) -> Episode:
    return Episode(task=env.task_name, instruction=env.instruction, states=np.asarray(slot["states"]),
                   actions=np.asarray(slot["actions"]), successes=np.asarray(slot["successes"]),
                   reset=env.reset_distribution.describe(), config=np.asarray(slot["config"]), seed=slot["seed"],
                   source="rollout")
