"""pi_RL^K as a policy: the frozen pi_base^K, the agent's acting on it, and the policy folder a finished Stage II run
writes.

``Stage2Run`` (``midas rl``, ``midas adapt``) writes ``RUN/policy`` when the run finishes, and ``midas eval --policy
RUN`` loads it through the registry (``midas.policies.loading``) by its type::

    config.json         type midas-stage2, the algorithm and its config section (the agent is rebuilt from it), the
                        chunk shape and embedding size, the base policy folder pi_base^K (its path relative to this
                        folder, or a shipped generalist's reference: "default" for Meta-World's, "default:libero" for
                        LIBERO's, ``folders.shipped_reference``) and that folder's fingerprint
                        (``inputs.policy_fingerprint``), the task, seed and online chunks, and the provenance of the
                        invocation that wrote it
    actor.safetensors   what acting needs (``Agent.acting_modules``): the actor; DSRL's acts in pi_base^K's noise space

Only the actor is stored: the critics, optimisers and replay stay in the run's ``state/``. A loaded policy acts as the
run's own evaluations do (``AdaptedPolicy``, deterministic), so it reproduces ``final_eval.json`` at the same seed.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from midas.algos.agent import Agent
from midas.algos.algorithms import AGENT_SECTIONS, make_agent, proprio_state
from midas.config import Config
from midas.errors import MidasError, reason
from midas.inputs import policy_fingerprint
from midas.io import atomic_directory, atomic_write_json
from midas.policies.folders import folder_reference, shipped_folder
from midas.policies.loading import STAGE2_TYPE, check_weights, load_policy, policy_meta, weights_record

FORMAT_VERSION = 1
ACTOR_FILE = "actor.safetensors"
REQUIRED = ("algorithm", "config", "chunk_shape", "embed_dim", "base", "base_sha256")


class FrozenBase:
    """pi_base^K, frozen: per observation batch, the learners' state (its embedding, then the proprioceptive part of
    the state when ``proprio_state``, a slice of it: ``algorithms.proprio_state``) and one base chunk."""

    def __init__(self, policy, proprio_state: slice | None = None):
        self.policy = policy.eval()
        self.proprio_state = proprio_state
        for p in policy.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def embed(self, obs: dict) -> torch.Tensor:
        """[B, D] pi_base^K's mean-pooled embedding, or [B, D + P] with the proprioceptive state (Meta-World: the
        hand position and gripper opening)."""
        embedding = self.policy.embed(obs)
        if self.proprio_state is None:
            return embedding
        return torch.cat([embedding, torch.as_tensor(obs["state"], dtype=embedding.dtype)[:, self.proprio_state]],
                         dim=-1)

    @torch.no_grad()
    def features(self, states: np.ndarray, instruction: str,
                 noise: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The learners' state and one base chunk (from ``noise``, or a fresh draw) at each state."""
        obs = self._obs(states, instruction)
        return self.embed(obs), self.policy.sample(obs, noise)

    @torch.no_grad()
    def chunk(self, states: np.ndarray, instruction: str, noise: torch.Tensor) -> torch.Tensor:
        """pi_base^K's chunk from the given noise at each state (no embedding: DSRL's decoder)."""
        return self.policy.sample(self._obs(states, instruction), noise)

    @staticmethod
    def _obs(states: np.ndarray, instruction: str) -> dict:
        return {"state": torch.as_tensor(states, dtype=torch.float32), "instruction": [instruction] * len(states)}


class AdaptedPolicy:
    """pi_RL^K for evaluation: the base chunk from the given noise, then the agent's deterministic action (or, with
    ``deterministic=False``, a sample of it, as the online episodes act)."""

    def __init__(self, base: FrozenBase, agent: Agent, deterministic: bool = True):
        self.base, self.agent, self.deterministic = base, agent, deterministic
        self.noise_shape = base.policy.noise_shape
        self.chunk_size = base.policy.chunk_size

    @torch.no_grad()
    def sample(self, obs, noise=None):
        embedding = self.base.embed(obs)
        base_chunk = self.base.policy.sample(obs, noise)
        chunk, _ = self.agent.act(embedding, base_chunk, noise, lambda n: self.base.policy.sample(obs, n),
                                  deterministic=self.deterministic)
        return chunk


def base_fingerprint(policy) -> str:
    """The fingerprint of the folder pi_base^K was loaded from (``load_policy`` records it as ``source_folder``),
    taken when a run opens it, so that a base changed on disk later does not pass for the one the run sat on."""
    folder = getattr(policy, "source_folder", None)
    if folder is None:
        raise MidasError("The base policy was not loaded from a policy folder: expected one from"
                         " midas.policies.loading.load_policy, so that the run's policy/ can name its base.")
    return policy_fingerprint(folder)


def save_stage2_policy(folder: Path, agent: Agent, config: Config, base_policy, base_sha256: str,
                       record: dict[str, Any]) -> None:
    """Write (or atomically replace) a Stage II policy folder: ``record`` (task, seed, ...) joins its config.json."""
    folder, base = Path(folder), Path(base_policy.source_folder).resolve()
    section = AGENT_SECTIONS[config.stage2.algorithm]
    # a shipped generalist by name, not by path: the folder stays valid wherever midas is installed
    reference = folder_reference(base) or os.path.relpath(base, folder.resolve())
    meta = {"type": STAGE2_TYPE, "format_version": FORMAT_VERSION, "algorithm": config.stage2.algorithm,
            "config": {section: config.to_dict()[section]}, "chunk_shape": list(base_policy.noise_shape),
            "embed_dim": base_policy.embed_dim, "proprio_state": config.stage2.proprio_state,
            "env_family": config.env.family, "base": reference,
            "base_sha256": base_sha256, **record}
    with atomic_directory(folder, overwrite=True) as tmp:
        save_file({k: v.detach().contiguous() for k, v in agent.tensors(agent.acting_modules()).items()},
                  str(tmp / ACTOR_FILE))
        atomic_write_json(tmp / "config.json", meta | weights_record(tmp, ACTOR_FILE))


def load_stage2(folder: str | Path) -> AdaptedPolicy:
    """pi_RL^K from a Stage II policy folder, acting deterministically; refuses missing or corrupt weights and a base
    policy that is not where the folder says or not the one the run sat on."""
    folder = Path(folder)
    meta = policy_meta(folder)
    if meta.get("format_version") != FORMAT_VERSION:
        raise MidasError(f"{str(folder)!r} is a Stage II policy of format {meta.get('format_version')!r}: expected"
                         f" {FORMAT_VERSION}.")
    missing = [key for key in REQUIRED if key not in meta]
    if missing:
        raise MidasError(f"{str(folder / 'config.json')!r} lacks {missing}: expected the config.json a finished"
                         " midas rl run writes.")
    shape = meta["chunk_shape"]
    wrong = [key for key, kind in (("algorithm", str), ("config", dict), ("base", str), ("base_sha256", str))
             if not isinstance(meta[key], kind)]
    if not (isinstance(shape, list) and len(shape) == 2 and all(type(n) is int for n in shape)):
        wrong.append("chunk_shape")
    if type(meta["embed_dim"]) is not int:
        wrong.append("embed_dim")
    if wrong:
        raise MidasError(f"{str(folder / 'config.json')!r} has a malformed {wrong[0]!r}: expected the config.json a"
                         " finished midas rl run writes.")
    base_policy = _load_base(folder, meta["base"], meta["base_sha256"])
    chunk_shape = tuple(meta["chunk_shape"])
    if tuple(base_policy.noise_shape) != chunk_shape or base_policy.embed_dim != meta["embed_dim"]:
        raise MidasError(f"The base policy of {str(folder)!r} makes chunks {tuple(base_policy.noise_shape)} and"
                         f" embeddings of {base_policy.embed_dim}: expected {chunk_shape} and {meta['embed_dim']}.")
    proprio = bool(meta.get("proprio_state", False))  # absent in folders written before the option
    family = meta.get("env_family", "metaworld")  # absent in folders written before families
    config = Config.from_dict({"env": {"family": family}, "stage2": {"algorithm": meta["algorithm"],
                                                                     "proprio_state": proprio}} | meta["config"])
    try:
        agent = make_agent(config, meta["embed_dim"], chunk_shape)
    except (RuntimeError, ValueError, TypeError, OverflowError, MemoryError) as error:  # sizes no agent can have
        raise MidasError(f"{str(folder / 'config.json')!r} describes no agent ({reason(error, 120)}): expected the"
                         " config.json a finished midas rl run writes.") from None
    _load_actor(agent, folder / ACTOR_FILE)
    check_weights(folder, meta)
    return AdaptedPolicy(FrozenBase(base_policy, proprio_state(config)), agent, deterministic=True)


def _load_base(folder: Path, reference: str, fingerprint: str):
    """pi_base^K as the policy folder names it, refused if it moved or its weights changed."""
    base = shipped_folder(reference) or (folder / reference).resolve()  # an old "default": Meta-World's
    if not (base / "config.json").exists():
        raise MidasError(f"The base policy of {str(folder)!r} is missing: no policy at {str(base)!r} ({reference!r}"
                         " from the policy folder): expected pi_base^K where it was when the run finished.")
    if policy_fingerprint(base) != fingerprint:
        raise MidasError(f"The base policy at {str(base)!r} is not the one {str(folder)!r} was trained on: expected"
                         f" weights with fingerprint {fingerprint[:12]}… (its config.json's base_sha256).")
    return load_policy(base)


def _load_actor(agent: Agent, path: Path) -> None:
    if not path.exists():
        raise MidasError(f"The weights file {str(path)!r} is missing: expected the safetensors actor of a Stage II"
                         " policy beside its config.json.")
    try:
        tensors = load_file(str(path))
    except (OSError, SafetensorError, RuntimeError) as error:
        why = reason(error)
        raise MidasError(f"Cannot read {str(path)!r} ({why}): expected the safetensors actor of a Stage II"
                         " policy.") from None
    modules = agent.acting_modules()
    if set(tensors) != set(agent.tensors(modules)):
        raise MidasError(f"The weights in {str(path)!r} are not those of the policy's {sorted(modules)} (other"
                         " tensor names): expected the file written with its config.json.")
    try:
        agent.load_tensors(tensors, modules)
    except RuntimeError:
        raise MidasError(f"The weights in {str(path)!r} do not fit the policy's config (a tensor of another shape):"
                         " expected the file written with its config.json.") from None
