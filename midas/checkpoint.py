"""Resumable training state without pickle: tensors in safetensors, everything else in JSON, one atomic folder.

A state folder holds ``tensors.safetensors`` (model, EMA and optimizer tensors, torch RNG state) and ``state.json``
(counters, optimizer hyper-parameters, numpy RNG state). It is written through :func:`midas.io.atomic_directory`, so an
interruption leaves the previous state intact.

Every state folder is sealed (:func:`seal`): its state.json records the SHA-256 of each other file in the folder
(``files``) and of its own content (``checksum``), and :func:`verify` checks both before anything is loaded, so a weights
file cut short, damaged or swapped for another one is refused with one sentence instead of loading (or failing deep in
safetensors or torch). A state without a seal (no ``checksum``: written before midas sealed its checkpoints, or with
its seal removed) is refused too: nothing it holds can be checked, and the fuzz test found damaged ones that loaded
silently. No shipped file is such a state (policy folders are not state folders; see ``midas.policies``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from midas.errors import MidasError, reason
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


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


def _content_sha256(state: dict[str, Any]) -> str:
    body = {k: v for k, v in state.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def seal(folder: Path, state: dict[str, Any]) -> dict[str, Any]:
    """``state`` with the SHA-256 of every file already in ``folder`` (``files``, by relative path) and of its own
    content (``checksum``): write it as the folder's state.json, last."""
    folder = Path(folder)
    files = {p.relative_to(folder).as_posix(): file_sha256(p) for p in sorted(folder.rglob("*"))
             if p.is_file() and p.name != STATE_FILE}
    sealed = {**state, "files": files}
    return sealed | {"checksum": _content_sha256(json.loads(json.dumps(sealed)))}


def read_state_json(folder: Path, what: str) -> dict[str, Any]:
    """A state folder's state.json, checked against its seal (``what`` names the folder's writer in messages)."""
    path = Path(folder) / STATE_FILE
    try:
        state = json.loads(path.read_bytes())
    except FileNotFoundError:
        raise MidasError(f"Training state {str(folder)!r} is incomplete ({STATE_FILE} missing): expected a folder"
                         f" written by {what}.") from None
    except (OSError, ValueError) as error:  # ValueError: bad JSON or bad UTF-8
        why = reason(error)
        raise MidasError(f"Training state {str(path)!r} cannot be read ({why}): expected the JSON file {what}"
                         " writes.") from None
    if not isinstance(state, dict):
        raise MidasError(f"Training state {str(path)!r} holds no JSON object: expected the file {what} writes.")
    verify(folder, state, what)
    return state


def verify(folder: Path, state: dict[str, Any], what: str) -> None:
    """Refuse a state folder whose state.json or files differ from what its seal records, or that has no seal."""
    folder = Path(folder)
    if "checksum" not in state:  # unsealed: damage to it could not be told from a good state
        raise MidasError(f"Training state {str(folder)!r} has no seal (no checksum in its {STATE_FILE}: written before"
                         f" midas sealed its checkpoints, or edited): expected a sealed checkpoint of {what}; start the"
                         " run again with a new --out.")
    files = state.get("files")
    if state["checksum"] != _content_sha256(state) or not isinstance(files, dict):
        raise MidasError(f"Training state {str(folder / STATE_FILE)!r} does not match its own checksum: expected the"
                         f" file {what} wrote (it was damaged or edited since).")
    for name, expected in sorted(files.items()):
        path = folder / name
        if not path.is_file():
            raise MidasError(f"Training state {str(folder)!r} is incomplete ({name} missing): expected every file its"
                             f" {STATE_FILE} records.")
        if file_sha256(path) != expected:
            raise MidasError(f"The checkpoint file {str(path)!r} does not match the SHA-256 its {STATE_FILE} records:"
                             f" expected the file {what} wrote with it (this one was cut short, damaged or swapped).")


def read_tensors(path: Path, what: str) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(path))
    except FileNotFoundError:
        raise MidasError(f"Training state {str(path.parent)!r} is incomplete ({path.name} missing): expected a folder"
                         f" written by {what}.") from None
    except (SafetensorError, OSError, RuntimeError, ValueError) as error:
        why = reason(error)
        raise MidasError(f"Cannot read {str(path)!r} ({why}): expected the safetensors file {what} writes.") from None


def save_state(folder: str | Path, tensors: dict[str, torch.Tensor], state: dict[str, Any]) -> None:
    """Write (or atomically replace) a sealed state folder."""
    with atomic_directory(Path(folder), overwrite=True) as tmp:
        save_file({k: v.detach().contiguous() for k, v in tensors.items()}, str(tmp / TENSORS_FILE))
        atomic_write_json(tmp / STATE_FILE, seal(tmp, state))


def load_state(folder: str | Path, what: str = "midas") -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    folder = Path(folder)
    state = read_state_json(folder, what)
    return read_tensors(folder / TENSORS_FILE, what), state
