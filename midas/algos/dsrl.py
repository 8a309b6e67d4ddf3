"""DSRL baseline (paper appendix "Baselines / DSRL"): SAC whose action is the initial flow noise of pi_base^K.

The actor, a tanh-Gaussian on the frozen embedding (through a bottleneck like MiDAS's), outputs the full [C, A] noise w in [-m, m] (m the noise
magnitude); the executed chunk is ``pi_base^K.sample(obs, noise=w)``, so the frozen policy decodes every action and
adaptation happens only through the noise. The critics Q(s, w) score noises, not chunks; the replay stores the noise
of each transition. No demonstration enters the replay (their noise is unknown); pi_base^K was cloned on them.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

from midas.algos.agent import Agent, Decode, Schedule
from midas.config import DSRLConfig
from midas.errors import MidasError
from midas.rl.losses import critic_loss
from midas.rl.networks import CriticEnsemble, ResidualActor, polyak_update


class Temperature(nn.Module):
    def __init__(self, initial: float):
        super().__init__()
        self.log_alpha = nn.Parameter(torch.tensor(math.log(initial)))

    def forward(self) -> torch.Tensor:
        return self.log_alpha.exp()


class DSRLAgent(Agent):
    uses_demos = False

    def __init__(self, embed_dim: int, chunk_shape: tuple[int, int], config: DSRLConfig, proprio_dim: int = 0):
        if config.noise_magnitude <= 0 or config.initial_temperature <= 0:
            raise MidasError("dsrl.noise_magnitude and dsrl.initial_temperature must be positive.")
        self.config, self.chunk_shape = config, tuple(chunk_shape)
        self.grad_clip = config.grad_clip
        self.schedule = Schedule(config.collect_env_steps, 0, 0, config.updates_per_step, config.updates_per_step)
        values = chunk_shape[0] * chunk_shape[1]
        self.actor = ResidualActor(embed_dim, values, config.bottleneck_dim, hidden=config.hidden,
                                   use_base_action=False, init_std=1.0, passthrough=proprio_dim)
        self.critics = CriticEnsemble(embed_dim, values, config.num_critics, config.bottleneck_dim, config.hidden,
                                      config.critic_layer_norm, passthrough=proprio_dim)
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.temperature = Temperature(config.initial_temperature)
        self.target_entropy = config.target_entropy_per_value * values
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=config.critic_lr, fused=True)
        self.temperature_optimizer = torch.optim.Adam(self.temperature.parameters(), lr=config.temperature_lr)

    def _noise(self, embedding: torch.Tensor, n: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` noises per state [B, n, C*A] in [-m, m] and their log-probabilities [B, n] (reparameterised)."""
        m = self.config.noise_magnitude
        squashed, log_prob = self.actor.sample_with_log_prob(embedding, None, n)
        return m * squashed, log_prob - squashed.shape[-1] * math.log(m)

    @torch.no_grad()
    def act(self, embedding: torch.Tensor, base_chunk: torch.Tensor | None, base_noise: torch.Tensor | None,
            decode: Decode, deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        if deterministic:  # evaluation: the mean noise, or the actor's distribution fed the evaluation's N(0, I) draw
            mu, std = self.actor.distribution(embedding, None)
            if self.config.stochastic_eval and base_noise is not None:
                mu = mu + std * base_noise.flatten(1)
            flat = self.config.noise_magnitude * torch.tanh(mu)
        else:
            flat = self._noise(embedding)[0][:, 0]
        noise = flat.view(-1, *self.chunk_shape)
        return decode(noise), noise

    def critic_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """SAC's soft TD target with clipped double Q, on the noise the transition was decoded from."""
        with torch.no_grad():
            next_noise, next_log_prob = self._noise(batch["next_embedding"])
            next_q = self.target_critics(batch["next_embedding"], next_noise).min(dim=0).values[:, 0]
            soft = next_q - self.temperature() * next_log_prob[:, 0]
            target = batch["reward"] + batch["discount"] * (1.0 - batch["terminal"]) * soft
        loss = critic_loss(self.critics, batch["embedding"], batch["noise"], target)
        norm = self._step(self.critic_optimizer, self.critics.parameters(), loss)
        polyak_update(self.target_critics, self.critics, self.config.tau)
        return {"critic_loss": loss.item() / self.config.num_critics, "critic_grad_norm": norm,
                "td_target": target.mean().item()}

    def actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        noise, log_prob = self._noise(batch["embedding"])
        for p in self.critics.parameters():
            p.requires_grad_(False)
        try:
            q = self.critics(batch["embedding"], noise).min(dim=0).values[:, 0]
        finally:
            for p in self.critics.parameters():
                p.requires_grad_(True)
        alpha = self.temperature().detach()
        loss = (alpha * log_prob[:, 0] - q).mean()
        self._step(self.actor_optimizer, self.actor.parameters(), loss)
        temperature_loss = -(self.temperature.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        self._step(self.temperature_optimizer, self.temperature.parameters(), temperature_loss)
        return {"actor_loss": loss.item(), "actor_q": q.mean().item(), "temperature": alpha.item(),
                "entropy": -log_prob.mean().item()}

    def warmup_actor_update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        return {}  # DSRL has no offline warmup

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "critics": self.critics, "target_critics": self.target_critics,
                "temperature": self.temperature}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor_optimizer": self.actor_optimizer, "critic_optimizer": self.critic_optimizer,
                "temperature_optimizer": self.temperature_optimizer}
