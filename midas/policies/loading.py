"""Load any midas policy folder by its ``config.json`` type; with no path, the shipped generalist."""

from __future__ import annotations

import json
from pathlib import Path

from midas.errors import MidasError

DEFAULT_GENERALIST = Path(__file__).resolve().parent / "checkpoints" / "generalist-ml45"


def load_policy(path: str | Path | None = None):
    """A generalist checkpoint, or a Stage I policy (adapters + head on top of its base checkpoint)."""
    from midas.policies.generalist.model import POLICY_TYPE, GeneralistPolicy

    folder = Path(path) if path is not None else DEFAULT_GENERALIST
    if not (folder / "config.json").exists() and (folder / "policy" / "config.json").exists():
        folder = folder / "policy"  # a run folder of midas pretrain or midas bc
    config = folder / "config.json"
    if not config.exists():
        where = "the shipped generalist" if path is None else repr(str(folder))
        raise MidasError(f"No policy at {where} (no {config.name}): expected a folder written by midas pretrain or midas bc.")
    try:
        kind = json.loads(config.read_text()).get("type")
    except json.JSONDecodeError as error:
        raise MidasError(f"{str(config)!r} is not valid JSON ({error.msg}).") from None
    if kind == POLICY_TYPE:
        return GeneralistPolicy.load(folder)
    from midas.algos.stage1 import STAGE1_TYPE, load_stage1

    if kind == STAGE1_TYPE:
        return load_stage1(folder)
    raise MidasError(f"{str(folder)!r} holds a policy of type {kind!r}: expected {POLICY_TYPE!r} or {STAGE1_TYPE!r}.")
