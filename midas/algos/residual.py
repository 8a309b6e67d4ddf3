"""MiDAS Stage II agent: a residual actor and a critic ensemble on the frozen pi_base^K (Algorithm 1, lines 2-22).

The agent owns networks and optimisers and exposes its updates; the shared online loop (``midas.algos.online``)
collects data and calls them (batch fields: ``midas.algos.agent``).
"""

from __future__ import annotations

import copy

import torch

from midas.algos.agent import EXPLORATION_NOISES, ResidualActorCritic, Schedule
from midas.config import StageIIConfig
from midas.errors import MidasError
from midas.rl.losses import (
    ASCENTS,
    DISTILLATION_LOSSES,
    PRECISIONS,
    TARGET_REDUCTIONS,
    anchor_mask,
    anchored_q_loss,
    best_refined,
    critic_loss,
    distillation_loss,
    ensemble_q_function,
    refine_elites,
    td_target,
    warmup_actor_loss,
)
from midas.rl.networks import CriticEnsemble, ResidualActor, frozen, polyak_update


DISTILLATION_TARGETS = ("best", "elites")
POLICY_EXTRACTIONS = ("parl", "qgrad")
ONLINE_ACTIONS = ("mean", "sample")
WARMUP_ACTOR_TARGETS = ("executed", "base")
WARMUP_ACTOR_SOURCES = ("mixed", "success")
CHOICES = {"parl_ascent": ASCENTS, "distillation": DISTILLATION_LOSSES, "target_reduction": TARGET_REDUCTIONS,
           "distillation_target": DISTILLATION_TARGETS,
           "policy_extraction": POLICY_EXTRACTIONS, "precision": PRECISIONS, "online_action": ONLINE_ACTIONS,
           "exploration_noise": EXPLORATION_NOISES,
           "warmup_actor_target": WARMUP_ACTOR_TARGETS, "warmup_actor_source": WARMUP_ACTOR_SOURCES}
"""The StageIIConfig fields that name one of a few choices, and those choices."""
AT_LEAST_ZERO = {
    "residual_scale": "0 (predict the executed chunk) or a positive scale (additive residual)",
    "collect_noise_std": "a std >= 0", "base_proposal_noise_std": "a std >= 0",
    "parl_candidate_noise_std": "a std >= 0", "exploration_std": "a std >= 0",
    "parl_value_pessimism": "0 (the ensemble mean) or a coefficient k > 0 of its std",
    "trust_region": "0 (off) or a radius > 0",
    "qgrad_penalty_weight": "a weight >= 0", "qgrad_filter_threshold": "a threshold >= 0",
    "demo_warmup_passes": "0 (off) or a positive number of passes over the demonstrations",
    "demo_chunk_stride": "0 (consecutive chunks) or a stride >= 1 in primitive steps",
}
"""The StageIIConfig fields that must not be negative, and what they may be."""


class ResidualAgent(ResidualActorCritic):
    def __init__(self, embed_dim: int, chunk_shape: tuple[int, int], config: StageIIConfig, gamma: float = 0.999,
                 proprio_dim: int = 0):
        for name, allowed in CHOICES.items():
            if getattr(config, name) not in allowed:
                raise MidasError(f"stage2.{name} is {getattr(config, name)!r}: expected one of {allowed}.")
        for name, expected in AT_LEAST_ZERO.items():
            if getattr(config, name) < 0:
                raise MidasError(f"stage2.{name} is {getattr(config, name)}: expected {expected}.")
        if config.residual_scale and config.distillation == "nll":
            raise MidasError("stage2.distillation=nll needs the executed-chunk actor: expected stage2.residual_scale=0.")
        ranked = config.candidates + config.parl_base_candidate + config.parl_data_candidate  # top-M among these
        extra = (" + the base chunk" if config.parl_base_candidate else "") + (
            " + the executed chunk" if config.parl_data_candidate else "")
        if config.elites > ranked:
            raise MidasError(f"stage2.elites is {config.elites}: expected at most the {ranked} ranked PA-RL candidates"
                             f" (stage2.candidates{extra}).")
        self.config, self.chunk_shape, self.gamma = config, tuple(chunk_shape), gamma
        self.warmup_actor_source = config.warmup_actor_source  # where the loop draws the warmup actor batches
        self.demo_chunk_stride = config.demo_chunk_stride or None
        self.grad_clip = config.grad_clip
        self.schedule = Schedule(config.warmup_env_steps, config.warmup_steps, config.warmup_updates,
                                 config.critic_updates_per_step, config.actor_updates_per_step,
                                 config.actor_start_env_steps, config.demo_warmup_passes)
        values = chunk_shape[0] * chunk_shape[1]
        self.actor = ResidualActor(embed_dim, values, config.bottleneck_dim, config.hidden, config.use_base_action,
                                   config.actor_init_std, config.residual_scale or None, proprio_dim)
        self.critics = CriticEnsemble(embed_dim, values, config.num_critics, config.bottleneck_dim, config.hidden,
                                      config.critic_layer_norm, passthrough=proprio_dim)
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=config.critic_lr, fused=True)
        self.trust_radius = None  # per action value [C*A]; inf where uncapped
        if config.trust_region:
            radius = torch.full(tuple(chunk_shape), float(config.trust_region))
            if config.trust_region_gripper_free:
                radius[:, -1] = float("inf")
            self.trust_radius = radius.flatten()

    # -- trust region (the paper's real-world PARL table) --------------------------------------------------------------
    def trust_box(self, base_chunk: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """[low, high] per action value around each base chunk, inside [-1, 1]: each [B, 1, C*A]."""
        base = base_chunk.flatten(1)[:, None]
        return (base - self.trust_radius).clamp(min=-1.0), (base + self.trust_radius).clamp(max=1.0)

    def project(self, chunks: torch.Tensor, base_chunk: torch.Tensor) -> torch.Tensor:
        if self.trust_radius is None:
            return chunks
        return chunks.clamp(*self.trust_box(base_chunk))

    @property
    def acts_with_mean(self) -> bool:
        return self.config.online_action == "mean"

    # -- updates -------------------------------------------------------------------------------------------------------
    def critic_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """TD on the chunked MDP with a' ~ pi_res(. | s', a'_base), then Polyak on the targets."""
        with torch.no_grad():
            next_chunk = self.project(self.actor.sample(batch["next_embedding"], batch["next_base_chunk"], 1),
                                      batch["next_base_chunk"])  # [B, 1, A']
            target_q = ensemble_q_function(self.target_critics, self.config.precision, self.config.compile)
            next_q = target_q(batch["next_embedding"], next_chunk)[..., 0]  # [J, B]
            target = td_target(batch["reward"], batch["discount"], batch["terminal"], next_q,
                               self.config.target_reduction)
            if self.config.clip_targets:  # rewards are -1 or 0 per chunk: every value lies in [-1 / (1 - gamma^C), 0]
                target = target.clamp(-1.0 / (1.0 - self.gamma ** self.chunk_shape[0]), 0.0)
        loss = critic_loss(self.critics, batch["embedding"], batch["chunk"], target, precision=self.config.precision,
                           compiled=self.config.compile)
        norm = self._step(self.critic_optimizer, self.critics.parameters(), loss)
        polyak_update(self.target_critics, self.critics, self.config.tau)
        return {"critic_loss": loss.item() / self.config.num_critics, "critic_grad_norm": norm,
                "td_target": target.mean().item()}

    def warmup_actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """Offline warmup: regress the actor's chunk at (s, a_base) onto the executed chunk (the demo's on demos) or
        onto a_base (eq. warmup), as ``warmup_actor_target`` says."""
        target = batch["chunk"] if self.config.warmup_actor_target == "executed" else batch["base_chunk"]
        loss = warmup_actor_loss(self.actor, batch["embedding"], batch["base_chunk"], self.config.learn_std, target)
        self._step(self.actor_optimizer, self.actor.parameters(), loss)
        return {"warmup_actor_loss": loss.item()}

    def actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        if self.config.policy_extraction == "qgrad":
            return self.q_gradient_actor_update(batch)
        return self.parl_actor_update(batch)

    def q_gradient_actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """The "qgrad" diagnostic: DICE-RL's anchored Q-gradient loss on this actor (the chunks projected into the
        trust region, if on) and these critics."""
        c = self.config
        embedding, base_chunk = batch["embedding"], batch["base_chunk"]
        base = base_chunk.flatten(1).clamp(-1.0, 1.0)[:, None]  # [B, 1, A']
        q_function = ensemble_q_function(self.critics, c.precision)
        with torch.no_grad():
            current = self.project(self.actor.mean_action(embedding, base_chunk)[:, None], base_chunk)
            q_current, q_base = q_function(embedding, torch.cat([current, base], dim=1)).mean(dim=0).unbind(dim=1)
            mask = anchor_mask(q_current, q_base, batch["mc_return"], c.qgrad_filter_threshold)
        chunks = self.project(self.actor.sample(embedding, base_chunk, c.candidates), base_chunk)  # [B, K, A']
        with frozen(self.critics):
            q = q_function(embedding, chunks).mean(dim=0)  # [B, K]
        distance = (chunks - base).pow(2).sum(-1).mean(-1)  # [B]
        loss = anchored_q_loss(q, distance, mask, c.qgrad_penalty_weight)
        norm = self._step(self.actor_optimizer, self.actor.parameters(), loss)
        with torch.no_grad():
            std = self.actor.distribution(embedding, base_chunk)[1].mean().item()
        # target_base_gap under PA-RL's name: here the actor's own mean chunk's distance to the base chunk
        return {"actor_loss": loss.item(), "actor_q": q.mean().item(), "penalty_on": mask.mean().item(),
                "target_base_gap": (current - base).abs().mean().item(), "actor_std": std, "actor_grad_norm": norm}

    def parl_actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """PA-RL: N candidates from pi_res per state (and the clipped base chunk, and the executed chunk), top-M by mean
        Q, gradient ascent on Q, distil the best refined elite (or all M)."""
        c = self.config
        base = batch["base_chunk"].flatten(1).clamp(-1.0, 1.0)[:, None]  # [B, 1, A']
        with torch.no_grad():
            candidates = self.actor.sample(batch["embedding"], batch["base_chunk"], c.candidates)
            if c.parl_candidate_noise_std:  # candidates spread as the online chunks are (exploration_std)
                candidates = (candidates + self.chunk_noise(candidates, c.parl_candidate_noise_std)).clamp(-1.0, 1.0)
            candidates = self.project(candidates, batch["base_chunk"])
            if c.parl_base_candidate:
                candidates = torch.cat([candidates, base], dim=1)
            if c.parl_data_candidate:  # in-sample: the chunk this transition executed
                executed = self.project(batch["chunk"].flatten(1).clamp(-1.0, 1.0)[:, None], batch["base_chunk"])
                candidates = torch.cat([candidates, executed], dim=1)
        box = self.trust_box(batch["base_chunk"]) if self.trust_radius is not None else (None, None)
        # The distillation regresses the actor's unprojected mean onto the in-box elites, so it is pulled inside.
        refined, q_before, q_after = refine_elites(self.critics, batch["embedding"], candidates, c.elites,
                                                   c.parl_steps, c.parl_step_size, *box, precision=c.precision,
                                                   ascent=c.parl_ascent, compiled=c.compile,
                                                   pessimism=c.parl_value_pessimism)
        target = best_refined(refined, q_after) if c.distillation_target == "best" else refined
        loss = distillation_loss(self.actor, batch["embedding"], batch["base_chunk"], target, c.distillation,
                                 c.learn_std)
        # target_base_gap: how far PA-RL's target lies from the base chunk per action value (the drift the critics
        # ask for); actor_std: the pre-tanh spread, which the sample MSE shrinks
        metrics = {"actor_loss": loss.item(), "elite_q_before": q_before.mean().item(),
                   "elite_q_after": q_after.mean().item(), "target_base_gap": (target - base).abs().mean().item()}
        with torch.no_grad():
            metrics["actor_std"] = self.actor.distribution(batch["embedding"], batch["base_chunk"])[1].mean().item()
        if c.success_bc_weight:
            bc = success_bc_loss(self.actor, batch)
            loss = loss + c.success_bc_weight * bc
            metrics["success_bc_loss"] = bc.item()
        self._step(self.actor_optimizer, self.actor.parameters(), loss)
        return metrics


def success_bc_loss(actor: ResidualActor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Squared error of the actor's mean chunk to the executed chunk, over the batch rows drawn from B_succ (0 if none)."""
    rows = batch["from_success"]
    error = (actor.mean_action(batch["embedding"], batch["base_chunk"]) - batch["chunk"].flatten(1)).pow(2).mean(-1)
    return (error * rows).sum() / rows.sum().clamp(min=1.0)
