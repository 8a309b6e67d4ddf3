"""What a policy folder is, read without loading it: its ``config.json`` type, where a run folder keeps its policy,
and the shipped generalists' folders (one per environment family, where midas ships one).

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

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"

SHIPPED_GENERALISTS: dict[str, Path] = {"metaworld": CHECKPOINTS / "generalist-ml45",
                                        "libero": CHECKPOINTS / "generalist-libero"}
"""Environment family name -> the folder of the generalist midas ships for it: the default base of a task of that
family when no ``--base`` is given. LIBERO's folder is not in the package yet: :func:`default_generalist` says so."""

PRETRAIN_TASKS = {"metaworld": "ML45-train", "libero": "LIBERO-Object,LIBERO-Spatial"}
"""Family name -> the ``midas pretrain --tasks`` that makes its generalist (what to run where none is shipped)."""

DEFAULT_GENERALIST = SHIPPED_GENERALISTS["metaworld"]
"""The Meta-World generalist: what a policy path of None meant before other families (kept for code that names it)."""

GENERALIST_TYPE = "midas-generalist"  # a generalist checkpoint: midas pretrain, or the shipped one
STAGE1_TYPE = "midas-stage1"  # pi_base^K: LoRA adapters and head on a generalist (midas bc, midas filtered-bc)
STAGE2_TYPE = "midas-stage2"  # pi_RL^K: a Stage II agent's actor on a frozen pi_base^K (midas rl, midas adapt)

RUN_POLICIES = ("policy", "stage2/policy")
"""Where a run folder keeps its policy: midas pretrain, bc, rl and filtered-bc in ``policy/``, midas adapt its
result (the Stage II policy) in ``stage2/policy/``. A run folder's own config.json (midas rl's, filtered-bc's) is the
run's settings, not a policy: the policy inside comes first."""


def default_generalist(family: str, flag: str = "--base") -> Path:
    """The folder of the generalist midas ships for ``family``; where it ships none, one sentence that says to pass
    ``flag`` a generalist pretrained on the family's tasks."""
    folder = SHIPPED_GENERALISTS.get(family)
    if folder is not None and (folder / "config.json").exists():
        return folder
    where = f" (no config.json in {str(folder)!r})" if folder is not None else ""
    tasks = f"--tasks {PRETRAIN_TASKS[family]}" if family in PRETRAIN_TASKS else "--tasks TASKS"
    raise MidasError(f"midas ships no generalist of the {family} family yet{where}: expected {flag} a generalist"
                     f" pretrained on its tasks (`midas pretrain {tasks}`).")


SHIPPED_REFERENCE = "default"
"""How a policy folder's config.json names a shipped generalist as its base instead of by path: ``default`` alone is
Meta-World's (as folders written before there were other families say), ``default:<family>`` another family's."""


def shipped_reference(family: str) -> str:
    """The base reference a policy folder writes for ``family``'s shipped generalist."""
    return SHIPPED_REFERENCE if family == "metaworld" else f"{SHIPPED_REFERENCE}:{family}"


def reference_family(reference: str) -> str | None:
    """The family whose shipped generalist a base reference names, or None where it names a path."""
    if reference == SHIPPED_REFERENCE:
        return "metaworld"
    prefix, colon, family = reference.partition(":")
    return family if prefix == SHIPPED_REFERENCE and colon and family else None


def shipped_folder(reference: str) -> Path | None:
    """The shipped generalist's folder a base reference names (present or not: the caller says what is missing), or
    None where the reference is a path; a family midas ships none of is refused in one sentence."""
    family = reference_family(reference)
    if family is None:
        return None
    if family not in SHIPPED_GENERALISTS:
        raise MidasError(f"The base {reference!r} names the shipped generalist of the {family} family: expected one of"
                         f" {sorted(SHIPPED_GENERALISTS)} (the families midas ships a generalist for).")
    return SHIPPED_GENERALISTS[family]


def folder_reference(folder: Path) -> str | None:
    """The base reference of ``folder`` where it is a shipped generalist's folder, else None."""
    found = [family for family, shipped in SHIPPED_GENERALISTS.items() if Path(folder).resolve() == shipped.resolve()]
    return shipped_reference(found[0]) if found else None


def policy_folder(path: str | Path | None = None) -> Path:
    """The folder holding the policy's config.json: the policy of a run folder (``RUN_POLICIES``), or ``path`` itself;
    with no path, the shipped Meta-World generalist (a command that knows its task passes its family's,
    ``inputs.base_or_default``)."""
    given = Path(path) if path is not None else SHIPPED_GENERALISTS["metaworld"]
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
