"""What a policy folder is, read without loading it: its ``config.json`` type, where a run folder keeps its policy,
and the shipped generalist's folder.

Nothing here imports torch, peft or the agents: the checks that only read a folder's type (``midas.inputs``) and the
policy formats (``generalist.model``, ``stage1_policy``, ``algos.stage2_policy``) import it, and the registry that
loads a folder by its type (``midas.policies.loading``) sits on top.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from midas.errors import MidasError, reason

DEFAULT_GENERALIST = Path(__file__).resolve().parent / "checkpoints" / "generalist-ml45"

GENERALIST_TYPE = "midas-generalist"  # a generalist checkpoint: midas pretrain, or the shipped one
STAGE1_TYPE = "midas-stage1"  # pi_base^K: LoRA adapters and head on a generalist (midas bc, midas filtered-bc)
STAGE2_TYPE = "midas-stage2"  # pi_RL^K: a Stage II agent's actor on a frozen pi_base^K (midas rl, midas adapt)

RUN_POLICIES = ("policy", "stage2/policy")
"""Where a run folder keeps its policy: midas pretrain, bc, rl and filtered-bc in ``policy/``, midas adapt its
result (the Stage II policy) in ``stage2/policy/``. A run folder's own config.json (midas rl's, filtered-bc's) is the
run's settings, not a policy: the policy inside comes first."""


def policy_folder(path: str | Path | None = None) -> Path:
    """The folder holding the policy's config.json: the policy of a run folder (``RUN_POLICIES``), or ``path`` itself;
    with no path, the shipped generalist."""
    given = Path(path) if path is not None else DEFAULT_GENERALIST
    found = [folder for folder in (*(given / sub for sub in RUN_POLICIES), given) if (folder / "config.json").exists()]
    folder = found[0] if found else given
    if not found:
        where = "the shipped generalist" if path is None else repr(str(folder))
        raise MidasError(f"No policy at {where} (no config.json): expected a policy folder, or a run folder of midas"
                         " pretrain, bc, rl, adapt or filtered-bc that has finished.")
    return folder


def policy_meta(path: str | Path | None = None) -> dict[str, Any]:
    """The policy's config.json (its ``type``; Stage I and II policies also record the ``tasks`` they learned)."""
    return read_config(policy_folder(path) / "config.json")


def read_config(config: Path) -> dict[str, Any]:
    """A policy folder's config.json as a dict, or one sentence on why it cannot be."""
    try:
        meta = json.loads(config.read_bytes())
    except json.JSONDecodeError as error:
        raise MidasError(f"{str(config)!r} is not valid JSON ({error.msg}).") from None
    except (OSError, ValueError) as error:  # ValueError: not UTF-8
        raise MidasError(f"Cannot read {str(config)!r} ({reason(error)}): expected a UTF-8 JSON file.") from None
    if not isinstance(meta, dict):
        raise MidasError(f"{str(config)!r} holds no policy description: expected a JSON object with a 'type'.")
    return meta


WEIGHTS_SHA256 = "weights_sha256"
"""The config.json key of a policy folder's weight files' SHA-256 (by file name), written with the folder and checked
when it loads: a weights file damaged or swapped since, that still parses, is refused. Folders written before midas
kept it (the shipped generalist) are not checked."""


def weights_record(folder: Path, *names: str) -> dict[str, dict[str, str]]:
    """The ``weights_sha256`` entry of a policy folder's config.json for its weight files ``names``."""
    return {WEIGHTS_SHA256: {name: hashlib.sha256((Path(folder) / name).read_bytes()).hexdigest() for name in names}}


def check_weights(folder: Path, meta: dict[str, Any]) -> None:
    """Refuse a policy folder whose weight files differ from the SHA-256 its config.json records (if it does)."""
    record = meta.get(WEIGHTS_SHA256)
    if record is None:
        return
    if not isinstance(record, dict):
        raise MidasError(f"{str(Path(folder) / 'config.json')!r} has a malformed {WEIGHTS_SHA256}: expected an object"
                         " of file names and SHA-256 digests.")
    for name, expected in sorted(record.items()):
        path = Path(folder) / str(name)
        try:
            found = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError:
            found = None
        if found != expected:
            raise MidasError(f"The weights file {str(path)!r} does not match the SHA-256 its config.json records:"
                             " expected the file written with it (this one was damaged or swapped since).")
