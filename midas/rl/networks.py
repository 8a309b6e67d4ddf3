"""Stage II networks (paper appendix "Implementation Details / MiDaS").

- ``Bottleneck``: linear -> LayerNorm -> tanh, from the frozen embedding [B, D] to the 200-d latent state.
- ``ResidualActor``: a 3x512 ReLU MLP on [bottleneck(embedding), flattened base chunk] with mean and log-std heads; a
  tanh-squashed diagonal Gaussian over the flattened *executed* chunk (it predicts a_exec, not an offset).
  With ``residual_scale`` set it is the additive ablation instead: a_exec = clip(a_base + scale * tanh(u), -1, 1).
- ``CriticEnsemble``: J Q-networks (3x512 ReLU) on [bottleneck(embedding), executed chunk]; the base chunk is not an
  input (DICE-RL's critics take it as ``context``). The J networks are one set of batched weights ([J, in, out], ``torch.baddbmm``) so that one fused Adam step
  updates all of them (PLATFORM_NOTES: 21 ms against 41 ms for a loop of modules).

The actor and the critic ensemble each own a bottleneck: the actor's is trained by the actor's losses (warmup regression,
PA-RL distillation), the critics' by the TD loss; the target ensemble keeps a Polyak copy of the critics' bottleneck.
"""

from __future__ import annotations

import contextlib
import math

import torch
import torch.nn.functional as F
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
ATANH_CLIP = 1 - 1e-6


class Bottleneck(nn.Module):
    """linear -> LayerNorm -> tanh; ``out_dim`` 0 passes the embedding through unchanged (``dsrl.bottleneck_dim=0``).

    The last ``passthrough`` input values (the robot's proprioceptive state, ``stage2.proprio_state``) skip the
    projection and join its output as they are, as the authors' release adds the state after its bottleneck.
    """

    def __init__(self, in_dim: int, out_dim: int, passthrough: int = 0):
        super().__init__()
        self.passthrough = passthrough
        self.out_dim = (out_dim + passthrough) if out_dim else in_dim
        self.linear = nn.Linear(in_dim - passthrough, out_dim) if out_dim else None
        self.norm = nn.LayerNorm(out_dim) if out_dim else None

    def forward(self, embedding: torch.Tensor) -> torch.Tensor:
        if self.linear is None:
            return embedding
        if not self.passthrough:
            return torch.tanh(self.norm(self.linear(embedding)))
        head, state = embedding[..., :-self.passthrough], embedding[..., -self.passthrough:]
        return torch.cat([torch.tanh(self.norm(self.linear(head))), state], dim=-1)


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.ReLU()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class ResidualActor(nn.Module):
    """pi_res(. | s, a_base) = tanh(N(mu(s, a_base), sigma^2(s, a_base))) over the flattened executed chunk (eq. 1)."""

    def __init__(self, embed_dim: int, chunk_values: int, bottleneck_dim: int = 200,
                 hidden: tuple[int, ...] = (512, 512, 512), use_base_action: bool = True, init_std: float = 0.1,
                 residual_scale: float | None = None, passthrough: int = 0):
        super().__init__()
        self.chunk_values, self.use_base_action, self.residual_scale = chunk_values, use_base_action, residual_scale
        self.bottleneck = Bottleneck(embed_dim, bottleneck_dim, passthrough)
        self.trunk = mlp(self.bottleneck.out_dim + (chunk_values if use_base_action else 0), hidden[:-1], hidden[-1])
        self.mean = nn.Linear(hidden[-1], chunk_values)
        self.log_std = nn.Linear(hidden[-1], chunk_values)
        # Start with a narrow, state-independent spread: warmup trains only the mean, so the initial std is what online
        # exploration starts with (not in the paper; a std of 1 before tanh would bury the base chunk in noise).
        nn.init.zeros_(self.log_std.weight)
        nn.init.constant_(self.log_std.bias, math.log(init_std))

    def distribution(self, embedding: torch.Tensor, base_chunk: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-tanh mean and std, each [B, C*A]."""
        x = self.bottleneck(embedding)
        if self.use_base_action:
            x = torch.cat([x, base_chunk.flatten(1)], dim=-1)
        h = F.relu(self.trunk(x))
        log_std = self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)
        return self.mean(h), log_std.exp()

    def compose(self, squashed: torch.Tensor, base_chunk: torch.Tensor) -> torch.Tensor:
        """The executed chunk from tanh(u) [B, K, C*A]: tanh(u) itself, or clip(a_base + scale * tanh(u)) (additive)."""
        if self.residual_scale is None:
            return squashed
        return (base_chunk.flatten(1)[:, None] + self.residual_scale * squashed).clamp(-1.0, 1.0)

    def _draw(self, embedding, base_chunk, n, generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        mu, std = self.distribution(embedding, base_chunk)
        eps = torch.randn((mu.shape[0], n, mu.shape[1]), generator=generator)
        return torch.tanh(mu[:, None] + std[:, None] * eps), eps, std

    def sample_squashed(self, embedding: torch.Tensor, base_chunk: torch.Tensor, n: int = 1,
                        generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` reparameterised draws of tanh(u) per state: [B, n, C*A] (before any composition with the base)."""
        return self._draw(embedding, base_chunk, n, generator)[0]

    def sample_with_log_prob(self, embedding: torch.Tensor, base_chunk: torch.Tensor, n: int = 1,
                             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """As :meth:`sample_squashed`, with the log-probability of each draw [B, n] (SAC's entropy term)."""
        squashed, eps, std = self._draw(embedding, base_chunk, n, generator)
        normal = -0.5 * eps.pow(2) - std.log()[:, None] - 0.5 * math.log(2 * math.pi)
        return squashed, (normal - torch.log1p(-squashed.pow(2).clamp(max=ATANH_CLIP))).sum(-1)

    def sample(self, embedding: torch.Tensor, base_chunk: torch.Tensor, n: int = 1,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` executed chunks per state: [B, n, C*A] in [-1, 1]."""
        return self.compose(self.sample_squashed(embedding, base_chunk, n, generator), base_chunk)

    def mean_action(self, embedding: torch.Tensor, base_chunk: torch.Tensor) -> torch.Tensor:
        """The deterministic executed chunk [B, C*A] (tanh(mu), composed with the base chunk if additive)."""
        return self.compose(torch.tanh(self.distribution(embedding, base_chunk)[0])[:, None], base_chunk)[:, 0]

    def log_prob(self, embedding: torch.Tensor, base_chunk: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """log pi(action | s, a_base) of executed chunks [B, K, C*A] (K candidates per state): [B, K]."""
        if self.residual_scale is not None:
            raise ValueError("log_prob of an additive residual actor is not defined where the clip is active.")
        mu, std = self.distribution(embedding, base_chunk)
        action = action.clamp(-ATANH_CLIP, ATANH_CLIP)
        pre = torch.atanh(action)
        normal = -0.5 * ((pre - mu[:, None]) / std[:, None]) ** 2 - std.log()[:, None] - 0.5 * math.log(2 * math.pi)
        return (normal - torch.log1p(-action.pow(2))).sum(-1)


class CriticEnsemble(nn.Module):
    """J Q-networks as batched weights: ``forward(embedding [B, D], chunk [B, K, C*A]) -> Q [J, B, K]``."""

    def __init__(self, embed_dim: int, chunk_values: int, num_critics: int = 10, bottleneck_dim: int = 200,
                 hidden: tuple[int, ...] = (512, 512, 512), layer_norm: bool = False, context_dim: int = 0,
                 passthrough: int = 0):
        super().__init__()
        self.num_critics, self.layer_norm, self.context_dim = num_critics, layer_norm, context_dim
        self.bottleneck = Bottleneck(embed_dim, bottleneck_dim, passthrough)
        sizes = [self.bottleneck.out_dim + context_dim + chunk_values, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = 1 / math.sqrt(fan_in)  # nn.Linear's default initialisation, per member
            self.weights.append(nn.Parameter(torch.empty(num_critics, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(num_critics, 1, fan_out).uniform_(-bound, bound)))
        # LayerNorm after each hidden layer (per member affine), as in RLPD's critics: it bounds how far Q can
        # extrapolate off the data's actions, which the actor's argmax would otherwise exploit
        widths = hidden if layer_norm else ()
        self.norm_scales = nn.ParameterList([nn.Parameter(torch.ones(num_critics, 1, h)) for h in widths])
        self.norm_shifts = nn.ParameterList([nn.Parameter(torch.zeros(num_critics, 1, h)) for h in widths])

    def forward(self, embedding: torch.Tensor, chunk: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        """``context`` [B, E] (DICE-RL: the flattened base chunk) joins the state when the ensemble has ``context_dim``."""
        return self.q_from_features(self.state_features(embedding, context), chunk)

    def state_features(self, embedding: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        """The state's part of every member's first layer, bias included: [J, B, H].

        The first layer is linear in [state, chunk], so it splits into W_s state + W_a chunk; PA-RL scores and refines
        many chunks at the same states, and computes this part once per batch instead of once per chunk and step.
        """
        state = self.bottleneck(embedding)
        if self.context_dim:
            state = torch.cat([state, context.flatten(1)], dim=-1)
        w = self.weights[0][:, :state.shape[-1]]  # [J, S, H]
        return torch.baddbmm(self.biases[0], state[None].expand(self.num_critics, -1, -1), w)

    def q_from_features(self, features: torch.Tensor, chunk: torch.Tensor) -> torch.Tensor:
        """Q [J, B, K] of chunks [B, K, A'] at states whose :meth:`state_features` are ``features`` [J, B, H]."""
        b, k, values = chunk.shape
        w = self.weights[0][:, -values:]  # [J, A', H]
        x = torch.bmm(chunk.reshape(1, b * k, values).expand(self.num_critics, -1, -1), w)
        x = (x.view(self.num_critics, b, k, -1) + features[:, :, None]).view(self.num_critics, b * k, -1)
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            if i and i == last:  # the 1-wide output layer in float32 even under bf16 autocast: bf16 would round Q ~ -100
                with torch.autocast(x.device.type, enabled=False):  # to steps of 0.5, coarser than what PA-RL ranks
                    x = torch.baddbmm(bias, x.float(), weight)
            elif i:
                x = torch.baddbmm(bias, x, weight)
            if i < last:
                if self.layer_norm:
                    x = F.layer_norm(x, x.shape[-1:]) * self.norm_scales[i] + self.norm_shifts[i]
                x = F.relu(x)
        return x.view(self.num_critics, b, k)


@contextlib.contextmanager
def frozen(module: nn.Module):
    """No gradients into ``module``'s parameters inside the block (an actor loss through the critics)."""
    for p in module.parameters():
        p.requires_grad_(False)
    try:
        yield module
    finally:
        for p in module.parameters():
            p.requires_grad_(True)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau source."""
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)
