"""What the shared Stage II loop (``midas.algos.online``) needs from an algorithm: its schedule, how it acts, and
its updates. MiDAS (``residual``), DICE-RL (``dice_rl``) and DSRL (``dsrl``) differ only here; ``algorithms``
builds the one a config names.

Batches are dicts of float tensors with the replay's fields: ``embedding [B, D]``, ``base_chunk [B, C, A]``,
``chunk [B, C, A]`` (executed), ``noise [B, C, A]`` (the flow noise the executed chunk was decoded from), ``reward``,
``discount``, ``terminal``, ``mc_return``, ``from_success`` (1 for rows drawn from B_succ), ``next_embedding``,
``next_base_chunk``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import torch

Decode = Callable[[torch.Tensor], torch.Tensor]  # flow noise [B, C, A] -> pi_base^K's chunk from it [B, C, A]


@dataclass(frozen=True)
class Schedule:
    """The phases of a run as an algorithm sizes them (the online budget and evaluations are the run's)."""

    collect_env_steps: int  # chunks of pi_base^K rollouts before any update
    warmup_steps: int  # offline steps after collection, each ``warmup_updates`` critic and actor updates
    warmup_updates: int
    critic_updates_per_step: float  # online, per chunked env step
    actor_updates_per_step: float
    actor_start_env_steps: int = 0  # online chunks before the first actor update
    demo_warmup_passes: int = 0  # before collection: passes x (demo transitions) warmup steps on the demos alone


class Agent:
    """Networks, optimisers and updates of one algorithm; subclasses set the class flags and implement the methods."""

    schedule: Schedule
    actor: torch.nn.Module
    uses_demos = True
    """The K demonstrations seed the replay (DSRL's noise-space replay cannot hold them: their noise is unknown)."""
    demos_in_main = True
    """Demonstrations go to B as well as to B_succ (DICE-RL keeps them only in its offline buffer)."""
    grow_success_buffer = True
    """Successful online episodes join B_succ (DICE-RL's offline buffer stays the demonstrations)."""
    demo_chunk_stride: int | None = None
    """Primitive steps between the starts of the demonstrations' chunk transitions: None cuts them into consecutive
    chunks (C), 1 takes a window at every step (C times as many transitions of the same demonstration)."""
    warmup_actor_source = "mixed"
    """Where warmup actor batches come from: "mixed" (the success-balanced batch) or "success" (B_succ alone)."""
    grad_clip = 1.0

    def success_ratio(self, online_env_steps: int) -> float | None:
        """The fraction of a batch from B_succ, or None for the replay's configured success balancing."""
        return None

    def act(self, embedding: torch.Tensor, base_chunk: torch.Tensor, base_noise: torch.Tensor, decode: Decode,
            deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """(executed chunks [B, C, A], the noise they were decoded from [B, C, A])."""
        raise NotImplementedError

    def critic_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        raise NotImplementedError

    def warmup_actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        raise NotImplementedError

    def actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        raise NotImplementedError

    def modules(self) -> dict[str, torch.nn.Module]:
        raise NotImplementedError

    def acting_modules(self) -> dict[str, torch.nn.Module]:
        """What :meth:`act` needs besides the config: the actor (MiDAS's and DICE-RL's residual actor, DSRL's
        noise-space actor); a finished run's ``policy/`` stores these alone (``midas.algos.stage2_policy``)."""
        return {"actor": self.actor}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        raise NotImplementedError

    # -- shared ---------------------------------------------------------------------------------------------------------
    def _step(self, optimizer: torch.optim.Optimizer, params, loss: torch.Tensor) -> float:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(params, self.grad_clip)
        optimizer.step()
        return float(norm)

    def tensors(self, modules: dict[str, torch.nn.Module] | None = None) -> dict[str, torch.Tensor]:
        """The weights of ``modules`` (default: all of the agent's) under flat names, ``actor.mean.weight``."""
        modules = self.modules() if modules is None else modules
        return {f"{name}.{k}": v for name, m in modules.items() for k, v in m.state_dict().items()}

    def load_tensors(self, tensors: dict[str, Any], modules: dict[str, torch.nn.Module] | None = None) -> None:
        """Load :meth:`tensors` output into ``modules`` (default: all); each module must find all of its weights."""
        for name, module in (self.modules() if modules is None else modules).items():
            module.load_state_dict({k[len(name) + 1:]: v for k, v in tensors.items() if k.startswith(name + ".")})


EXPLORATION_NOISES = ("step", "chunk")
"""How exploration noise varies over a chunk: independent per primitive step, or one offset held over the chunk."""


class ResidualActorCritic(Agent):
    """What MiDAS and DICE-RL share: ``actor`` (a ``ResidualActor``), ``critics`` and ``target_critics``, one Adam
    each for actor and critics, and acting by the actor's sample (training) or its mean chunk (evaluation), plus the
    config's ``exploration_std`` noise (varying as ``exploration_noise`` says) in training episodes."""

    actor: torch.nn.Module
    critics: torch.nn.Module
    target_critics: torch.nn.Module
    actor_optimizer: torch.optim.Optimizer
    critic_optimizer: torch.optim.Optimizer
    chunk_shape: tuple[int, int]
    config: Any  # with exploration_std and exploration_noise

    @property
    def acts_with_mean(self) -> bool:
        """Whether training episodes start from the actor's mean chunk instead of a sample."""
        return False

    @torch.no_grad()
    def act(self, embedding: torch.Tensor, base_chunk: torch.Tensor, base_noise: torch.Tensor | None = None,
            decode: Decode | None = None, deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Executed chunks [B, C, A] and the base noise. Evaluation: the actor's mean chunk. Training: its sample (or
        mean, ``acts_with_mean``), plus exploration noise, clipped to the box and projected again."""
        if deterministic or self.acts_with_mean:
            flat = self.actor.mean_action(embedding, base_chunk)
        else:
            flat = self.actor.sample(embedding, base_chunk, 1)[:, 0]
        flat = self.project(flat[:, None], base_chunk)[:, 0]
        if not deterministic and self.config.exploration_std:
            noisy = (flat + self.chunk_noise(flat, self.config.exploration_std)).clamp(-1.0, 1.0)
            flat = self.project(noisy[:, None], base_chunk)[:, 0]
        return flat.view(-1, *self.chunk_shape), base_noise

    def chunk_noise(self, chunks: torch.Tensor, std: float) -> torch.Tensor:
        """Gaussian noise of ``std`` for flattened chunks [..., C*A]: independent per value ("step"), or one offset per
        action value held over the chunk's C steps ("chunk"), as the config's ``exploration_noise`` says."""
        steps, action_dim = self.chunk_shape
        shape = (*chunks.shape[:-1], 1 if self.config.exploration_noise == "chunk" else steps, action_dim)
        noise = std * torch.randn(shape, dtype=chunks.dtype, device=chunks.device)
        return noise.expand(*chunks.shape[:-1], steps, action_dim).reshape(chunks.shape)

    def project(self, chunks: torch.Tensor, base_chunk: torch.Tensor) -> torch.Tensor:
        """The policy's chunks [B, K, C*A] from the actor's; identity unless a subclass bounds them (a trust region)."""
        return chunks

    def modules(self) -> dict[str, torch.nn.Module]:
        return {"actor": self.actor, "critics": self.critics, "target_critics": self.target_critics}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor_optimizer": self.actor_optimizer, "critic_optimizer": self.critic_optimizer}
