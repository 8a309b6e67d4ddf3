"""Load any midas policy folder by its ``config.json`` type; with no path, the shipped generalist."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from midas.errors import MidasError

DEFAULT_GENERALIST = Path(__file__).resolve().parent / "checkpoints" / "generalist-ml45"


def policy_folder(path: str | Path | None = None) -> Path:
    """The folder holding the policy's config.json: ``path`` itself, or ``path/policy`` for a run folder of midas
    pretrain or midas bc; with no path, the shipped generalist."""
    folder = Path(path) if path is not None else DEFAULT_GENERALIST
    if not (folder / "config.json").exists() and (folder / "policy" / "config.json").exists():
        folder = folder / "policy"  # a run folder of midas pretrain or midas bc
    if not (folder / "config.json").exists():
        where = "the shipped generalist" if path is None else repr(str(folder))
        raise MidasError(f"No policy at {where} (no config.json): expected a folder written by midas pretrain or midas bc.")
    return folder


def policy_meta(path: str | Path | None = None) -> dict[str, Any]:
    """The policy's config.json (its ``type``; a Stage I policy also records the ``tasks`` it was cloned on)."""
    config = policy_folder(path) / "config.json"
    try:
        meta = json.loads(config.read_text())
    except json.JSONDecodeError as error:
        raise MidasError(f"{str(config)!r} is not valid JSON ({error.msg}).") from None
    if not isinstance(meta, dict):
        raise MidasError(f"{str(config)!r} holds no policy description: expected a JSON object with a 'type'.")
    return meta


def load_policy(path: str | Path | None = None):
    """A generalist checkpoint, or a Stage I policy (adapters + head on top of its base checkpoint)."""
    from midas.policies.generalist.model import POLICY_TYPE, GeneralistPolicy

    folder = policy_folder(path)
    kind = policy_meta(path).get("type")
    if kind == POLICY_TYPE:
        return GeneralistPolicy.load(folder)
    from midas.algos.stage1 import STAGE1_TYPE, load_stage1

    if kind == STAGE1_TYPE:
        return load_stage1(folder)
    raise MidasError(f"{str(folder)!r} holds a policy of type {kind!r}: expected {POLICY_TYPE!r} or {STAGE1_TYPE!r}.")
