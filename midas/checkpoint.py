"""Resumable training state without pickle: tensors in safetensors, everything else in JSON, one atomic folder.

A state folder holds ``tensors.safetensors`` (model, EMA and optimizer tensors, torch RNG state) and ``state.json``
(counters, optimizer hyper-parameters, numpy RNG state). It is written through :func:`midas.io.atomic_directory`, so an
interruption leaves the previous state intact.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from midas.errors import MidasError
from midas.io import atomic_directory, atomic_write_json

TENSORS_FILE = "tensors.safetensors"
STATE_FILE = "state.json"


def optimizer_state(optimizer: torch.optim.Optimizer, prefix: str) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split ``optimizer.state_dict()`` into named tensors and a JSON-able rest."""
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entry in state["state"].items():
        for name, value in entry.items():
            if torch.is_tensor(value):
                tensors[f"{prefix}.{index}.{name}"] = value.detach().clone().contiguous()
            else:
                scalars.setdefault(str(index), {})[name] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def load_optimizer_state(optimizer: torch.optim.Optimizer, prefix: str, tensors: dict[str, torch.Tensor],
                         meta: dict[str, Any]) -> None:
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        if key.startswith(prefix + "."):
            index, name = key[len(prefix) + 1:].split(".", 1)
            state.setdefault(int(index), {})[name] = value
    for index, entry in meta["scalars"].items():
        state.setdefault(int(index), {}).update(entry)
    groups = [dict(group, betas=tuple(group["betas"])) if "betas" in group else group for group in meta["param_groups"]]
    optimizer.load_state_dict({"state": state, "param_groups": groups})


def rng_state() -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    return {"rng.torch": torch.get_rng_state()}, {}


def numpy_rng_state(rng: np.random.Generator) -> dict[str, Any]:
    return rng.bit_generator.state


def restore_numpy_rng(rng: np.random.Generator, state: dict[str, Any]) -> None:
    rng.bit_generator.state = state


def save_state(folder: str | Path, tensors: dict[str, torch.Tensor], state: dict[str, Any]) -> None:
    """Write (or atomically replace) a state folder."""
    with atomic_directory(Path(folder), overwrite=True) as tmp:
        save_file({k: v.detach().contiguous() for k, v in tensors.items()}, str(tmp / TENSORS_FILE))
        atomic_write_json(tmp / STATE_FILE, state)


def load_state(folder: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    folder = Path(folder)
    try:
        state = json.loads((folder / STATE_FILE).read_text())
        tensors = load_file(str(folder / TENSORS_FILE))
    except FileNotFoundError as error:
        raise MidasError(f"Training state {str(folder)!r} is incomplete ({Path(error.filename).name} missing):"
                         " expected a folder written by midas.") from None
    except (json.JSONDecodeError, SafetensorError, OSError, RuntimeError) as error:
        raise MidasError(f"Training state {str(folder)!r} cannot be read ({error}): expected a folder written by midas.") from None
    return tensors, state
