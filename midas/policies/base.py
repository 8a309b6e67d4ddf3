"""The BasePolicy protocol: what Stage I, Stage II and the baselines need from a pre-trained generalist.

Observations are batched dicts: ``{"state": Tensor[B, S], "instruction": list[str]}`` (images later, beside them).
Actions live in the normalised box [-1, 1]; a chunk is ``[C, A]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import torch

ObsBatch = dict[str, Any]


@runtime_checkable
class BasePolicy(Protocol):
    chunk_size: int
    action_dim: int
    embed_dim: int

    @property
    def noise_shape(self) -> tuple[int, int]:
        """Shape of the initial flow-matching noise of one sample: ``(C, A)`` (DSRL steers through it)."""
        ...

    def embed(self, obs: ObsBatch) -> torch.Tensor:
        """The backbone's token embeddings, mean-pooled: ``[B, D]`` (the paper's "VLM embedding")."""
        ...

    def sample(self, obs: ObsBatch, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Action chunks ``[B, C, A]``, integrating the flow from ``noise`` ``[B, C, A]`` (drawn if None)."""
        ...

    def loss(self, batch: dict[str, Any]) -> torch.Tensor:
        """The flow-matching loss on ``{"obs": ObsBatch, "chunk": Tensor[B, C, A]}``."""
        ...

    def lora_target_modules(self) -> list[str]:
        """Names of the backbone's linear layers that take LoRA adapters in Stage I."""
        ...

    def head_modules(self) -> list[str]:
        """Names of the modules trained fully in Stage I (the action head)."""
        ...

    def save(self, folder: str | Path) -> None:
        """Write the policy as safetensors + JSON (never pickle)."""
        ...
