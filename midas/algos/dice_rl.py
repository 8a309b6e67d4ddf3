"""DICE-RL baseline (paper appendix "Baselines / DICE-RL"): an additive residual with a filtered TD3+BC-style anchor.

- Actor: tanh-Gaussian delta over the flattened chunk on [bottleneck(embedding), base chunk];
  a_exec = clip(a_base + alpha * delta, -1, 1).
- Critics: an ensemble of 10 on [bottleneck(embedding), base chunk, executed chunk], mean-reduced, Polyak targets.
- Critic target: r + gamma^steps (1 - terminal) mean_K mean_j Qbar_j(s', a'_k), K = 16 samples of the current actor
  at s', no entropy term.
- Actor loss: -mean_K Q(s, a_k) + lambda alpha^2 ||delta_k||^2 on the states where the anchor is on; it is off exactly
  where Q(s, a_cur) >= Q(s, a_base) and Q(s, a_cur) - MC(s) <= epsilon (a_cur the actor's mean chunk, MC the data's
  discounted return from s). Or, with ``policy_extraction="parl"`` (a diagnostic, neither paper's method), MiDAS's
  PA-RL extraction on these critics: rank N residual samples and the zero residual, refine the top M by gradient
  ascent inside the residual's reach, regress the actor's mean chunk onto the best.
- Data: the demonstrations are a separate, frozen offline buffer (B_succ here, never grown); B holds only rollouts.
  Each batch takes a fraction from the offline buffer, decayed linearly from 0.5 to 0.1 over the first 500 online
  steps. Warmup: the actor behaviour-clones the demonstrations' chunks while the critics learn by TD.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F

from midas.algos.agent import EXPLORATION_NOISES, ResidualActorCritic, Schedule
from midas.config import DiceRLConfig
from midas.errors import MidasError
from midas.rl.losses import (
    PRECISIONS,
    anchor_mask,
    anchored_q_loss,
    best_refined,
    critic_loss,
    ensemble_q_function,
    refine_elites,
)
from midas.rl.networks import CriticEnsemble, ResidualActor, frozen, polyak_update


POLICY_EXTRACTIONS = ("td3bc", "parl")


class DiceRLAgent(ResidualActorCritic):
    demos_in_main = False
    grow_success_buffer = False
    warmup_actor_source = "success"

    def __init__(self, embed_dim: int, chunk_shape: tuple[int, int], config: DiceRLConfig, proprio_dim: int = 0):
        if not 0 < config.residual_scale:
            raise MidasError(f"dice_rl.residual_scale is {config.residual_scale}: expected a positive scale.")
        if config.action_samples < 1:
            raise MidasError(f"dice_rl.action_samples is {config.action_samples}: expected a positive integer.")
        if config.policy_extraction not in POLICY_EXTRACTIONS:
            raise MidasError(f"dice_rl.policy_extraction is {config.policy_extraction!r}: expected one of "
                             f"{POLICY_EXTRACTIONS}.")
        if config.exploration_std < 0:
            raise MidasError(f"dice_rl.exploration_std is {config.exploration_std}: expected a std >= 0.")
        if config.exploration_noise not in EXPLORATION_NOISES:
            raise MidasError(f"dice_rl.exploration_noise is {config.exploration_noise!r}: expected one of "
                             f"{EXPLORATION_NOISES}.")
        if config.precision not in PRECISIONS:
            raise MidasError(f"dice_rl.precision is {config.precision!r}: expected one of {PRECISIONS}.")
        if config.parl_elites > config.parl_candidates + 1:
            raise MidasError(f"dice_rl.parl_elites is {config.parl_elites}: expected at most the "
                             f"{config.parl_candidates + 1} ranked candidates (dice_rl.parl_candidates + the base chunk).")
        self.config, self.chunk_shape = config, tuple(chunk_shape)
        self.grad_clip = config.grad_clip
        self.schedule = Schedule(config.collect_env_steps, config.warmup_steps, config.warmup_updates,
                                 config.critic_updates_per_step, config.actor_updates_per_step)
        values = chunk_shape[0] * chunk_shape[1]
        self.actor = ResidualActor(embed_dim, values, config.bottleneck_dim, config.hidden, True, config.actor_init_std,
                                   residual_scale=config.residual_scale, passthrough=proprio_dim)
        self.critics = CriticEnsemble(embed_dim, values, config.num_critics, config.bottleneck_dim, config.hidden,
                                      context_dim=values, passthrough=proprio_dim)
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=config.critic_lr, fused=True)

    def success_ratio(self, online_env_steps: int) -> float:
        """The offline (demonstration) fraction of a batch: linear from start to end over ``ratio_decay_steps``."""
        c = self.config
        progress = min(1.0, online_env_steps / c.ratio_decay_steps) if c.ratio_decay_steps > 0 else 1.0
        return c.offline_ratio_start + progress * (c.offline_ratio_end - c.offline_ratio_start)

    def critic_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        with torch.no_grad():
            next_embedding, next_base = batch["next_embedding"], batch["next_base_chunk"]
            next_chunks = self.actor.sample(next_embedding, next_base, self.config.action_samples)  # [B, K, A']
            target_q = ensemble_q_function(self.target_critics, self.config.precision)
            next_q = target_q(next_embedding, next_chunks, next_base).mean(dim=2).mean(dim=0)
            target = batch["reward"] + batch["discount"] * (1.0 - batch["terminal"]) * next_q  # [B]
        loss = critic_loss(self.critics, batch["embedding"], batch["chunk"], target, batch["base_chunk"],
                           precision=self.config.precision)
        norm = self._step(self.critic_optimizer, self.critics.parameters(), loss)
        polyak_update(self.target_critics, self.critics, self.config.tau)
        return {"critic_loss": loss.item() / self.config.num_critics, "critic_grad_norm": norm,
                "td_target": target.mean().item()}

    def warmup_actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """Demo BC: the actor's mean executed chunk regresses onto the demonstration's chunk."""
        loss = F.mse_loss(self.actor.mean_action(batch["embedding"], batch["base_chunk"]), batch["chunk"].flatten(1))
        self._step(self.actor_optimizer, self.actor.parameters(), loss)
        return {"warmup_actor_loss": loss.item()}

    def penalty_mask(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """1 where the zero-residual anchor applies; 0 where Q(s, a_cur) >= Q(s, a_base) and Q(s, a_cur) - MC <= eps."""
        with torch.no_grad():
            embedding, base = batch["embedding"], batch["base_chunk"]
            current = self.actor.mean_action(embedding, base)[:, None]
            q_both = ensemble_q_function(self.critics, self.config.precision)(
                embedding, torch.cat([current, base.flatten(1)[:, None]], dim=1), base)
            q_current, q_base = q_both.mean(dim=0).unbind(dim=1)
        return anchor_mask(q_current, q_base, batch["mc_return"], self.config.filter_threshold)

    def actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        if self.config.policy_extraction == "parl":
            return self.parl_actor_update(batch)
        c = self.config
        embedding, base = batch["embedding"], batch["base_chunk"]
        mask = self.penalty_mask(batch)
        delta = self.actor.sample_squashed(embedding, base, c.action_samples)  # [B, K, A']
        chunks = self.actor.compose(delta, base)
        with frozen(self.critics):
            q = ensemble_q_function(self.critics, c.precision)(embedding, chunks, base).mean(dim=0)  # [B, K]
        distance = c.residual_scale ** 2 * delta.pow(2).sum(-1).mean(-1)  # [B]
        loss = anchored_q_loss(q, distance, mask, c.penalty_weight)
        self._step(self.actor_optimizer, self.actor.parameters(), loss)
        with torch.no_grad():  # the pre-tanh spread of the residual, which is all DICE-RL's exploration
            std = self.actor.distribution(embedding, base)[1].mean().item()
        return {"actor_loss": loss.item(), "actor_q": q.mean().item(), "penalty_on": mask.mean().item(),
                "residual_norm": delta.detach().pow(2).sum(-1).sqrt().mean().item(), "actor_std": std}

    def parl_actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """PA-RL on DICE-RL's critics: the candidates are residual samples and the base chunk (zero residual), the
        ascent stays within the residual's reach (a_base +- alpha, inside [-1, 1]), the target is the best refined."""
        c = self.config
        embedding, base = batch["embedding"], batch["base_chunk"]
        flat_base = base.flatten(1)[:, None]  # [B, 1, A']
        with torch.no_grad():
            candidates = torch.cat([self.actor.sample(embedding, base, c.parl_candidates), flat_base.clamp(-1.0, 1.0)],
                                   dim=1)
        reach = ((flat_base - c.residual_scale).clamp(min=-1.0), (flat_base + c.residual_scale).clamp(max=1.0))
        refined, q_before, q_after = refine_elites(self.critics, embedding, candidates, c.parl_elites, c.parl_steps,
                                                   c.parl_step_size, *reach, precision=c.precision, context=base,
                                                   compiled=c.compile)
        target = best_refined(refined, q_after)[:, 0]
        loss = F.mse_loss(self.actor.mean_action(embedding, base), target)
        self._step(self.actor_optimizer, self.actor.parameters(), loss)
        return {"actor_loss": loss.item(), "elite_q_before": q_before.mean().item(),
                "elite_q_after": q_after.mean().item(), "target_base_gap": (target - flat_base[:, 0]).abs().mean().item()}
