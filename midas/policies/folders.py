"""What a policy folder is, read without loading it: its ``config.json`` type, where a run folder keeps its policy,
and the shipped generalist's folder.

Nothing here imports torch, peft or the agents: the checks that only read a folder's type (``midas.inputs``) and the
policy formats (``generalist.model``, ``stage1_policy``, ``algos.stage2_policy``) import it, and the registry that
loads a folder by its type (``midas.policies.loading``) sits on top.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from midas.errors import MidasError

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
    config = policy_folder(path) / "config.json"
    try:
        meta = json.loads(config.read_text())
    except json.JSONDecodeError as error:
        raise MidasError(f"{str(config)!r} is not valid JSON ({error.msg}).") from None
    if not isinstance(meta, dict):
        raise MidasError(f"{str(config)!r} holds no policy description: expected a JSON object with a 'type'.")
    return meta
