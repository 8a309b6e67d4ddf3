"""The embedded generalist: a language-conditioned transformer backbone with a flow-matching action-chunk head.

Built like a VLA at a size for 2 CPU cores. The backbone reads one token for the instruction (a cached MiniLM sentence
embedding) and one token per part of the state, as the config's ``state_tokens`` slice it: Meta-World's 39-d state as
hand, object 1, object 2 at t and at t-1, goal (7 tokens, the shipped checkpoint's); LIBERO's 114-d state as its
``STATE_PARTS`` (end effector position and rotation, fingers, arm joints, 10 object slots, articulation: 15 tokens).
Its mean-pooled output tokens are the embedding Stage II learns on. The head denoises a chunk [C, A] with rectified
flow: a residual MLP reads the noisy chunk, the flow time and a projection of all backbone tokens (computed once per
observation, so the 10 Euler steps of sampling cost only the MLP); sampling integrates the velocity field from a
given initial noise. A cross-attention head over the tokens was measured first: 32 ms per chunk against the MLP's
few ms.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from midas.errors import MidasError, reason
from midas.io import atomic_write_json
from midas.policies.language import LANGUAGE_DIM, InstructionEncoder
from midas.policies.folders import GENERALIST_TYPE, check_weights, read_config, weights_record

if TYPE_CHECKING:
    from midas.envs.base import EnvSpec

POLICY_TYPE = GENERALIST_TYPE
FORMAT_VERSION = 1
# Slices of Meta-World's 39-d observation, one token each: the shipped checkpoint's layout, and the one a config.json
# without "state_tokens" (written before the field existed) means.
STATE_TOKENS = {"hand": (0, 4), "object_1": (4, 11), "object_2": (11, 18), "hand_prev": (18, 22),
                "object_1_prev": (22, 29), "object_2_prev": (29, 36), "goal": (36, 39)}
METAWORLD_TOKENS = tuple((name, lo, hi) for name, (lo, hi) in STATE_TOKENS.items())
TOKEN_LAYOUTS = {"metaworld": METAWORLD_TOKENS}
"""A family's state tokens where the generalist slices its state otherwise than the family's ``EnvSpec.parts`` (a
family not listed gets one token per named part). Meta-World's keeps the gripper with the hand and splits the
previous frame per object, as the shipped checkpoint was trained."""


@dataclass(frozen=True)
class GeneralistConfig:
    """Sizes of the generalist (each field documented; saved with every checkpoint)."""

    state_dim: int = 39
    """Length of the state vector (Meta-World's goal-visible observation)."""
    chunk_size: int = 10
    """C: actions per chunk (PARL table: action chunk length 10)."""
    action_dim: int = 4
    """A: Meta-World's dx, dy, dz, gripper."""
    width: int = 128
    """Token width of the backbone (and the embedding size D that Stage II sees)."""
    backbone_layers: int = 4
    heads: int = 4
    """Attention heads per backbone layer."""
    ffn_width: int = 256
    head_width: int = 256
    """Hidden width of the flow-matching head's residual MLP."""
    head_layers: int = 3
    """Residual blocks in the head."""
    time_features: int = 64
    """Sinusoidal features of the flow time."""
    flow_steps: int = 10
    """Euler steps when sampling (pi0-style 10-step integration)."""
    state_tokens: tuple[tuple[str, int, int], ...] = METAWORLD_TOKENS
    """The backbone's state tokens, in order: (name, start, stop) slices of the state, one linear projection each
    (default Meta-World's 7; :meth:`for_env` takes a family's)."""

    @classmethod
    def for_env(cls, spec: EnvSpec, **sizes: int) -> GeneralistConfig:
        """The config of a generalist for a family's environments: their state size, action size, chunk length and
        state tokens (``TOKEN_LAYOUTS``, else one per part of ``spec.parts``); ``sizes`` override the widths."""
        tokens = TOKEN_LAYOUTS.get(spec.family, tuple(spec.parts))
        if not tokens:
            raise MidasError(f"The {spec.family} family names no parts of its state (EnvSpec.parts): expected the"
                             " named slices the generalist makes its state tokens of.")
        return cls(state_dim=spec.state_dim, action_dim=spec.action_dim, chunk_size=spec.chunk_size,
                   state_tokens=tuple(tuple(part) for part in tokens), **sizes)


def token_layout_problem(tokens: Any, state_dim: int) -> str | None:
    """What is wrong with a ``state_tokens`` layout for states of ``state_dim`` values, in words; None if nothing."""
    if not isinstance(tokens, (list, tuple)) or not tokens:
        return "is not a non-empty list of [name, start, stop]"
    names = set()
    for part in tokens:
        if not (isinstance(part, (list, tuple)) and len(part) == 3 and isinstance(part[0], str)
                and all(isinstance(v, int) and not isinstance(v, bool) for v in part[1:])):
            return f"holds {json.dumps(part)[:40]}, not a [name, start, stop]"
        name, lo, hi = part
        if not name.isidentifier() or name in names:
            return f"names a token {name!r}: expected distinct Python identifiers"
        if not 0 <= lo < hi <= state_dim:
            return f"slices {name!r} as [{lo}, {hi}): expected 0 <= start < stop <= state_dim {state_dim}"
        names.add(name)
    return None


class Attention(nn.Module):
    """Multi-head attention with separate q/k/v/out linear layers, so that LoRA can target each by name."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q_proj, self.k_proj, self.v_proj = (nn.Linear(width, width) for _ in range(3))
        self.out_proj = nn.Linear(width, width)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        context = x if context is None else context
        b, n, w = x.shape
        split = lambda t: t.view(b, -1, self.heads, w // self.heads).transpose(1, 2)  # noqa: E731  [B, H, N, W/H]
        out = F.scaled_dot_product_attention(split(self.q_proj(x)), split(self.k_proj(context)), split(self.v_proj(context)))
        return self.out_proj(out.transpose(1, 2).reshape(b, n, w))


class Block(nn.Module):
    """Pre-norm transformer block."""

    def __init__(self, width: int, heads: int, ffn_width: int):
        super().__init__()
        self.norm_1 = nn.LayerNorm(width)
        self.attn = Attention(width, heads)
        self.norm_2 = nn.LayerNorm(width)
        self.ffn_in = nn.Linear(width, ffn_width)
        self.ffn_out = nn.Linear(ffn_width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm_1(x))
        return x + self.ffn_out(F.gelu(self.ffn_in(self.norm_2(x))))


class ResidualMLPBlock(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.fc_1 = nn.Linear(width, width)
        self.fc_2 = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.fc_2(F.gelu(self.fc_1(self.norm(x))))


def flow_time_frequencies(width: int) -> torch.Tensor:
    half = width // 2
    return 1000.0 * torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32) / half)


def flow_time_features(t: torch.Tensor, frequencies: torch.Tensor) -> torch.Tensor:
    """Sinusoidal features of the flow time t in [0, 1]: ``[B] -> [B, 2 len(frequencies)]``."""
    angles = t[:, None] * frequencies[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


MAX_SIZE = 4096  # a size in a checkpoint's config above this is damage, not a model (it would allocate gigabytes)


def _config_of(values: Any, config_file: Path) -> GeneralistConfig:
    """The GeneralistConfig a checkpoint's config.json describes: its known fields, each a positive integer."""
    names = [f.name for f in dataclasses.fields(GeneralistConfig)]
    if not isinstance(values, dict) or set(values) - set(names):
        raise MidasError(f"{str(config_file)!r} has an unexpected config (its 'config' is not an object of {names}).")
    values = dict(values)
    tokens = values.pop("state_tokens", None)  # absent: a Meta-World checkpoint from before the field
    for name, value in values.items():
        if not (isinstance(value, int) and not isinstance(value, bool) and 0 < value <= MAX_SIZE):
            raise MidasError(f"{str(config_file)!r} has config {name} {json.dumps(value)[:40]}: expected a positive"
                             f" integer up to {MAX_SIZE}.")
    if tokens is None and values.get("state_dim", GeneralistConfig.state_dim) != GeneralistConfig.state_dim:
        raise MidasError(f"{str(config_file)!r} has config state_dim {values['state_dim']} and no state_tokens:"
                         " expected the layout of its state tokens (only Meta-World's 39-d checkpoints may omit it).")
    if tokens is not None:
        problem = token_layout_problem(tokens, values.get("state_dim", GeneralistConfig.state_dim))
        if problem:
            raise MidasError(f"{str(config_file)!r} has config state_tokens that {problem}: expected the layout midas"
                             " wrote with the weights.")
        values["state_tokens"] = tuple(tuple(part) for part in tokens)
    config = GeneralistConfig(**values)
    if config.width % config.heads:
        raise MidasError(f"{str(config_file)!r} has config heads {config.heads}, which do not divide its width"
                         f" {config.width}: expected the config midas wrote with the weights.")
    return config


class GeneralistPolicy(nn.Module):
    """The embedded generalist; implements :class:`midas.policies.base.BasePolicy`."""

    def __init__(self, config: GeneralistConfig | None = None, encoder: InstructionEncoder | None = None):
        super().__init__()
        self.config = config = config or GeneralistConfig()
        problem = token_layout_problem(config.state_tokens, config.state_dim)
        if problem:
            raise MidasError(f"The generalist's state_tokens {problem}: expected slices of its {config.state_dim}-d"
                             " state.")
        self.chunk_size, self.action_dim, self.embed_dim = config.chunk_size, config.action_dim, config.width
        self.encoder = encoder or InstructionEncoder()
        w = config.width
        self.language_proj = nn.Linear(LANGUAGE_DIM, w)
        tokens = config.state_tokens
        self.state_proj = nn.ModuleDict({name: nn.Linear(hi - lo, w) for name, lo, hi in tokens})
        self.token_type = nn.Parameter(torch.zeros(1 + len(tokens), w))
        self.backbone = nn.ModuleList(Block(w, config.heads, config.ffn_width) for _ in range(config.backbone_layers))
        self.backbone_norm = nn.LayerNorm(w)
        # Action head: h = context(tokens) + action_in(noisy chunk) + time_in(t), residual MLP, velocity of the chunk.
        hw, chunk_values = config.head_width, config.chunk_size * config.action_dim
        self.context_in = nn.Linear((1 + len(tokens)) * w, hw)
        self.action_in = nn.Linear(chunk_values, hw)
        self.time_in = nn.Linear(config.time_features, hw)
        self.head = nn.ModuleList(ResidualMLPBlock(hw) for _ in range(config.head_layers))
        self.head_norm = nn.LayerNorm(hw)
        self.velocity_out = nn.Linear(hw, chunk_values)
        self.register_buffer("time_frequencies", flow_time_frequencies(config.time_features), persistent=False)
        # State normalisation, set from the pretraining data (saved with the weights).
        self.register_buffer("state_mean", torch.zeros(config.state_dim))
        self.register_buffer("state_std", torch.ones(config.state_dim))
        nn.init.normal_(self.token_type, std=0.02)

    # -- protocol -----------------------------------------------------------------------------------------------------
    @property
    def noise_shape(self) -> tuple[int, int]:
        return (self.chunk_size, self.action_dim)

    def lora_target_modules(self) -> list[str]:
        return [f"backbone.{i}.{name}" for i in range(len(self.backbone))
                for name in ("attn.q_proj", "attn.k_proj", "attn.v_proj", "attn.out_proj", "ffn_in", "ffn_out")]

    def head_modules(self) -> list[str]:
        return ["context_in", "action_in", "time_in", "head", "head_norm", "velocity_out"]

    def set_state_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.state_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.state_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-2))

    def recenter_state_normalization(self, states: torch.Tensor, max_sd: float, min_std: float = 0.0) -> list[int]:
        """Move the normalisation's mean to the mean of ``states`` [N, S] for every state value whose mean there lies
        more than ``max_sd`` of its standard deviations away (Stage I's ``state_recenter_sd``), and raise those
        values' stds to at least ``min_std`` (``state_recenter_std``; 0 keeps them). Returns the indices moved."""
        mean = torch.as_tensor(states, dtype=torch.float32).mean(dim=0)
        far = ((mean - self.state_mean) / self.state_std).abs() > max_sd
        self.state_mean.copy_(torch.where(far, mean, self.state_mean))
        self.state_std.copy_(torch.where(far, self.state_std.clamp_min(min_std), self.state_std))
        return far.nonzero().flatten().tolist()

    def _check_obs(self, obs: dict[str, Any]) -> torch.Tensor:
        state = torch.as_tensor(obs["state"], dtype=torch.float32)
        if state.ndim != 2 or state.shape[1] != self.config.state_dim:
            raise MidasError(f"Observation state has shape {tuple(state.shape)}: expected [B, {self.config.state_dim}].")
        if len(obs["instruction"]) != len(state):
            raise MidasError(f"{len(obs['instruction'])} instructions for {len(state)} states: expected one per state.")
        return state

    def tokens(self, obs: dict[str, Any]) -> torch.Tensor:
        """Backbone output tokens ``[B, 1 + len(state_tokens), W]``: the instruction's, then each state token's."""
        state = (self._check_obs(obs) - self.state_mean) / self.state_std
        language = self.encoder(list(obs["instruction"])).to(state.device)
        parts = [self.language_proj(language)]
        parts += [self.state_proj[name](state[:, lo:hi]) for name, lo, hi in self.config.state_tokens]
        x = torch.stack(parts, dim=1) + self.token_type
        for block in self.backbone:
            x = block(x)
        return self.backbone_norm(x)

    def embed(self, obs: dict[str, Any]) -> torch.Tensor:
        return self.tokens(obs).mean(dim=1)

    def head_context(self, tokens: torch.Tensor) -> torch.Tensor:
        """The head's view of the backbone tokens ``[B, N, W] -> [B, head_width]``, computed once per observation."""
        return self.context_in(tokens.flatten(1))

    def velocity(self, x: torch.Tensor, t: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """The flow's velocity at noisy chunk ``x`` [B, C, A] and time ``t`` [B], given :meth:`head_context`."""
        h = context + self.action_in(x.flatten(1)) + self.time_in(flow_time_features(t, self.time_frequencies))
        for block in self.head:
            h = block(h)
        return self.velocity_out(self.head_norm(h)).view(x.shape)

    def loss(self, batch: dict[str, Any], flow_samples: int = 1) -> torch.Tensor:
        """Rectified-flow loss: x_t = (1 - t) noise + t chunk, regress the velocity chunk - noise at t ~ U[0, 1].

        ``flow_samples`` (noise, t) pairs per observation share one backbone pass: the head is the cheap part, so
        several flow samples per observation give more signal per backbone gradient.
        """
        chunk = torch.as_tensor(batch["chunk"], dtype=torch.float32)
        if chunk.ndim != 3 or chunk.shape[1:] != self.noise_shape:
            raise MidasError(f"Action chunks have shape {tuple(chunk.shape)}: expected [B, {self.chunk_size}, {self.action_dim}].")
        context = self.head_context(self.tokens(batch["obs"]))
        if flow_samples > 1:
            context = context.repeat_interleave(flow_samples, dim=0)
            chunk = chunk.repeat_interleave(flow_samples, dim=0)
        noise = torch.randn_like(chunk)
        t = torch.rand(len(chunk))
        x_t = (1 - t[:, None, None]) * noise + t[:, None, None] * chunk
        return F.mse_loss(self.velocity(x_t, t, context), chunk - noise)

    @torch.no_grad()
    def sample(self, obs: dict[str, Any], noise: torch.Tensor | None = None) -> torch.Tensor:
        """Integrate the flow from ``noise`` (t = 0) to a chunk (t = 1) in ``flow_steps`` Euler steps; clipped to [-1, 1]."""
        context = self.head_context(self.tokens(obs))
        b = len(context)
        x = torch.randn(b, *self.noise_shape) if noise is None else torch.as_tensor(noise, dtype=torch.float32).clone()
        if x.shape != (b, *self.noise_shape):
            raise MidasError(f"Noise has shape {tuple(x.shape)}: expected {(b, *self.noise_shape)}.")
        steps = self.config.flow_steps
        for i in range(steps):
            t = torch.full((b,), i / steps)
            x = x + self.velocity(x, t, context) / steps
        return x.clamp(-1.0, 1.0)

    # -- persistence ----------------------------------------------------------------------------------------------------
    def save(self, folder: str | Path) -> None:
        """``model.safetensors`` (weights and the cached instruction embeddings) + ``config.json``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        texts = sorted(self.encoder.cache)
        tensors = {k: v.detach().contiguous() for k, v in self.state_dict().items()}
        if texts:
            tensors["instruction_embeddings"] = torch.stack([self.encoder.cache[t] for t in texts])
        tmp = folder / ".model.safetensors.tmp"
        save_file(tensors, str(tmp))
        os.chmod(tmp, 0o644)  # safetensors writes 0600
        tmp.replace(folder / "model.safetensors")
        atomic_write_json(folder / "config.json", {"type": POLICY_TYPE, "format_version": FORMAT_VERSION,
                                                   "config": dataclasses.asdict(self.config), "instructions": texts,
                                                   **weights_record(folder, "model.safetensors")})

    def save_atomic(self, folder: str | Path) -> None:
        """:meth:`save` into a new folder that replaces ``folder`` only once complete."""
        from midas.io import atomic_directory

        with atomic_directory(Path(folder), overwrite=True) as tmp:
            self.save(tmp)

    @classmethod
    def load(cls, folder: str | Path, expect_chunk_size: int | None = None,
             expect_action_dim: int | None = None) -> GeneralistPolicy:
        """Load a checkpoint, refusing a corrupt one or one whose chunk length or action size differ from the expected."""
        folder = Path(folder)
        config_file = folder / "config.json"
        if not config_file.exists():
            raise MidasError(f"No config.json in {str(folder)!r}: expected a generalist checkpoint folder.")
        meta = read_config(config_file)
        if meta.get("type") != POLICY_TYPE or meta.get("format_version") != FORMAT_VERSION:
            raise MidasError(f"{str(folder)!r} holds a {meta.get('type')!r} checkpoint of format {meta.get('format_version')!r}:"
                             f" expected {POLICY_TYPE!r} format {FORMAT_VERSION}.")
        config = _config_of(meta.get("config"), config_file)
        for name, expected in (("chunk_size", expect_chunk_size), ("action_dim", expect_action_dim)):
            if expected is not None and getattr(config, name) != expected:
                raise MidasError(f"Checkpoint {str(folder)!r} has {name} {getattr(config, name)}: expected {expected}.")
        try:
            tensors = load_file(str(folder / "model.safetensors"))
        except (OSError, RuntimeError, SafetensorError) as error:
            raise MidasError(f"Cannot read {str(folder / 'model.safetensors')!r} ({reason(error)}): expected safetensors weights.") from None
        table = tensors.pop("instruction_embeddings", None)
        texts = meta.get("instructions", [])
        if not (isinstance(texts, list) and all(isinstance(t, str) for t in texts)):
            raise MidasError(f"{str(config_file)!r} has instructions {str(texts)[:60]!r}: expected a list of the"
                             " instruction strings whose embeddings model.safetensors holds.")
        cache = (dict(zip(texts, table)) if table is not None and table.ndim == 2 and len(table) == len(texts)
                 else {})
        try:
            policy = cls(config, InstructionEncoder(cache))
        except (AssertionError, ValueError, RuntimeError, TypeError) as error:  # e.g. heads that do not divide width
            raise MidasError(f"{str(config_file)!r} describes no model ({reason(error)}): expected the config"
                             " midas wrote with the weights.") from None
        expected_shapes = {k: tuple(v.shape) for k, v in policy.state_dict().items()}
        found_shapes = {k: tuple(v.shape) for k, v in tensors.items()}
        if expected_shapes != found_shapes:
            wrong = sorted(set(expected_shapes.items()) ^ set(found_shapes.items()))[:3]
            raise MidasError(f"Weights in {str(folder)!r} do not match its config (first differences: {wrong}):"
                             " expected the tensors the config describes.")
        policy.load_state_dict(tensors)
        check_weights(folder, meta)
        return policy
