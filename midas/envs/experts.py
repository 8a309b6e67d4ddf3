"""Scripted demonstrations: Meta-World's hand-written expert policies, or LIBERO-Long's scripts
(``midas.envs.libero_experts``), run through the chunked environment."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from midas import stop
from midas.data.episodes import Episode
from midas.envs.metaworld_env import ChunkedMetaWorldEnv
from midas.errors import MidasError


def make_expert(env):
    """The scripted demonstrator of ``env``'s task: Meta-World's policy, or a LIBERO-Long script."""
    if env.spec.family == "libero":
        from midas.envs.libero_experts import LiberoScriptedExpert

        return LiberoScriptedExpert(env)
    return ScriptedExpert(env.task.name)


class ScriptedExpert:
    """Meta-World's scripted policy for one task, queried per primitive step from the 39-d state."""

    def __init__(self, task: str):
        from metaworld.policies import ENV_POLICY_MAP

        self._policy = ENV_POLICY_MAP[f"{task}-v3"]()

    def act(self, state: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(self._policy.get_action(np.asarray(state, dtype=np.float64))), -1.0, 1.0)


def episode_seed(seed: int, attempt: int) -> int:
    """The reset seed of attempt ``attempt`` of a collection run with seed ``seed``: reproducible one by one."""
    return int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])


NOISE_LABELS = ("executed", "expert")


def run_expert_episode(env: ChunkedMetaWorldEnv, expert: ScriptedExpert, seed: int,
                       noise_std: float = 0.0, noise_label: str = "executed") -> Episode:
    """Reset ``env`` with ``seed`` and run the expert closed-loop, primitive step by primitive step, to success or the limit.

    The expert reacts at every step (it is a feedback controller); the chunked MDP view of the episode is built later
    from the stored per-step data (``midas.data.replay.episode_to_chunks``). With ``noise_std`` > 0, a Gaussian offset
    of that std per action value, drawn anew every chunk length of primitive steps and held in between, is added to
    the expert's action (clipped to the box) and executed. ``noise_label`` says which action is stored: "executed",
    the noisy one, so that the demonstrations show many chunks per state, as a human's would (the generalist's
    pretraining data); or "expert", the expert's own action at the state the noise led to, so that the demonstration
    shows the correction back to the task off its clean path (recovery demonstrations, as in DART, Laskey et al. 2017).
    With "expert", a stored transition's next state is the one the executed (noisy) action reached.
    """
    if noise_label not in NOISE_LABELS:
        raise MidasError(f"The expert noise's label is {noise_label!r}: expected one of {', '.join(NOISE_LABELS)}.")
    obs, info = env.reset(seed=seed)
    if hasattr(expert, "start"):  # a stateful script (LIBERO) starts over on the new scene
        expert.start()
    states, actions, successes = [obs["state"]], [], []
    state = obs["state"]
    noise_rng = np.random.default_rng([seed, 1])
    while env.steps < env.config.max_episode_steps:
        action = executed = expert.act(state)
        if noise_std > 0:  # the first step (0) always draws, so the offset exists before it is used
            if env.steps % env.config.chunk_size == 0:
                offset = noise_rng.normal(0.0, noise_std, env.spec.action_dim)
            executed = np.clip(action + offset, -1.0, 1.0)
        next_state, success = env.step_primitive(executed)
        state = next_state.astype(np.float32)
        states.append(state)
        actions.append((executed if noise_label == "executed" else action).astype(np.float32))
        successes.append(success)
        if success:
            break
    return Episode(
        task=env.task.name,
        instruction=env.instruction,
        states=np.asarray(states, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        successes=np.asarray(successes, dtype=bool),
        reset=env.reset_distribution.describe(),
        config=np.asarray(info["config"], dtype=np.float64),
        seed=seed,
        source="scripted_expert",
    )


@dataclass
class CollectionResult:
    episodes: list[Episode]
    attempts: int
    failures: int


def iter_expert_episodes(env: ChunkedMetaWorldEnv, seed: int, max_attempts: int,
                         noise_std: float = 0.0, noise_label: str = "executed") -> Iterator[Episode]:
    """Expert episodes with per-attempt seeds, successful or not."""
    expert = make_expert(env)
    for attempt in range(max_attempts):
        yield run_expert_episode(env, expert, episode_seed(seed, attempt), noise_std, noise_label)


def collect_demonstrations(
    env: ChunkedMetaWorldEnv, num: int, seed: int, max_attempts: int | None = None, progress=None,
    noise_std: float = 0.0, noise_label: str = "executed",
) -> CollectionResult:
    """Collect ``num`` successful expert episodes, discarding failures, within ``max_attempts`` tries (default 10 num);
    ``noise_std`` and ``noise_label``: the held action noise of :func:`run_expert_episode` and the action stored."""
    if num <= 0:
        raise MidasError(f"Number of demonstrations is {num}: expected a positive integer.")
    if not noise_std >= 0:
        raise MidasError(f"The expert's action noise std is {noise_std}: expected a value >= 0.")
    max_attempts = max_attempts if max_attempts is not None else 10 * num
    kept: list[Episode] = []
    attempts = 0
    for episode in iter_expert_episodes(env, seed, max_attempts, noise_std, noise_label):
        stop.check()  # a safe point (midas.stop): demonstrations cut short are not written
        attempts += 1
        if episode.success:
            kept.append(episode)
            if progress is not None:
                progress.update(1)
        if len(kept) == num:
            break
    if len(kept) < num:
        raise MidasError(
            f"The scripted expert succeeded in {len(kept)} of {attempts} tries on {env.task.name}: expected {num}"
            " successes; raise --max-tries or choose another reset distribution."
        )
    return CollectionResult(kept, attempts, attempts - len(kept))
