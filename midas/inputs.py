"""Inputs checked against what they claim before a command writes anything.

Demonstrations say which task they show (each episode's ``task``), a Stage I policy says which tasks it was cloned on
(its config.json's ``tasks``), and a run folder says what it was made from (its run.json, with fingerprints of the
demonstrations and of the base policy's weights). A command whose inputs disagree with ``--task`` or with the run
folder it would continue is refused with one sentence before it creates a folder or a file: found late, the same
mistake costs a Stage I training (``midas adapt`` with demonstrations of another task), or silently continues a run
from other inputs (``midas bc`` run again with other demonstrations).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from midas.data.episodes import Episode
from midas.errors import MidasError
from midas.policies.folders import GENERALIST_TYPE, STAGE1_TYPE, default_generalist, policy_folder, policy_meta


def demos_fingerprint(episodes: Sequence[Episode]) -> str:
    """SHA-256 of the episodes' tasks, states, actions and success flags: the same demonstrations wherever they lie."""
    digest = hashlib.sha256()
    for episode in episodes:
        digest.update(episode.task.encode() + b"\0")
        for array in (episode.states, episode.actions, episode.successes):
            digest.update(str(array.shape).encode())
            digest.update(array.tobytes())
    return digest.hexdigest()


def policy_fingerprint(path: str | Path | None) -> str:
    """SHA-256 of a policy's weight files (a Stage I policy's adapters name their base's weights by its hash)."""
    folder = policy_folder(path)
    digest = hashlib.sha256()
    for weights in sorted(folder.glob("*.safetensors")):
        digest.update(weights.name.encode() + b"\0" + weights.read_bytes())
    digest.update(str(policy_meta(path).get("base_sha256")).encode())
    return digest.hexdigest()


def check_demos(episodes: Sequence[Episode], task: str, source: str | Path, successes: bool = True) -> None:
    """Refuse demonstrations of another task than ``task`` (and, with ``successes``, ones that do not succeed)."""
    wrong = sorted({ep.task for ep in episodes} - {task})
    if wrong:
        raise MidasError(f"{str(source)!r} holds demonstrations of {wrong}: expected only {task!r} (the --task).")
    failed = [ep.seed for ep in episodes if not ep.success]
    if successes and failed:
        raise MidasError(f"{str(source)!r} holds {len(failed)} unsuccessful demonstration(s) (seeds {failed}):"
                         f" expected successful demonstrations of {task!r}.")


BASE_KINDS = {GENERALIST_TYPE: "a generalist checkpoint (the shipped one, or midas pretrain's)",
              STAGE1_TYPE: "a Stage I policy (a midas bc run folder)"}
"""The policies a base can be, in words: what Stage I and II sit on (a Stage II policy is not a base)."""


def base_or_default(base: str | Path | None, task: str, flag: str = "--base") -> str | Path:
    """``base`` as given, or with none the generalist midas ships for ``task``'s family (``folders.default_generalist``:
    one sentence naming ``flag`` where it ships none), so that a LIBERO task never falls back on Meta-World's."""
    if base is not None:
        return base
    from midas.envs.registry import find_task  # imports mujoco: only where a default must be found

    return default_generalist(find_task(task)[0].name, flag)


def check_base(base: str | Path | None, task: str, flag: str = "--base",
               kind: str | tuple[str, ...] = tuple(BASE_KINDS)) -> dict[str, Any]:
    """Refuse a policy of another type than ``kind`` (one or several), or a Stage I policy cloned on another task than
    ``task``; return the policy's config.json. The generalist is multi-task: any task goes."""
    meta = policy_meta(base)
    kinds = (kind,) if isinstance(kind, str) else kind
    if meta.get("type") not in kinds:
        what = " or ".join(BASE_KINDS[k] for k in kinds)
        raise MidasError(f"{flag} {str(base)!r} holds a policy of type {meta.get('type')!r}: expected {what}.")
    tasks = meta.get("tasks") if meta.get("type") == STAGE1_TYPE else None
    if tasks is not None and task not in tasks:
        raise MidasError(f"{flag} {str(base)!r} is a Stage I policy of {tasks} (its config.json): expected one"
                         f" cloned on {task!r}, the --task.")
    return meta


def policy_shapes(policy) -> tuple[int | None, tuple[int, int]]:
    """A loaded policy's state size (None where it does not say) and chunk shape [C, A]; a Stage II policy's are
    its frozen base's."""
    inner = getattr(getattr(policy, "base", None), "policy", policy)
    return getattr(getattr(inner, "config", None), "state_dim", None), tuple(policy.noise_shape)


def check_fits(what: str, state_dim: int | None, chunk_shape: Sequence[int], task: str, spec: Any) -> None:
    """Refuse a policy (``what``, in words) whose state size or chunk shape are not those of ``task``'s environments
    (``spec``, the family's ``EnvSpec``): a Meta-World policy on a LIBERO task is one sentence, not a shape error deep
    in a network."""
    if (state_dim is None or state_dim == spec.state_dim) and tuple(chunk_shape) == spec.chunk_shape:
        return
    takes = f"takes {state_dim}-d states and " if state_dim is not None else ""
    raise MidasError(f"{what} {takes}makes chunks of shape {tuple(chunk_shape)}: expected {spec.state_dim}-d states"
                     f" and chunks of shape {spec.chunk_shape} for {task!r}, a task of the {spec.family} family (a"
                     " policy trained on that family's tasks).")


def check_resumed_inputs(run_dir: str | Path, saved: dict[str, Any], given: dict[str, Any],
                         names: dict[str, str]) -> None:
    """Refuse to continue a run from other inputs than those its run.json recorded (``saved``); a key recorded by
    neither side (runs from before fingerprints were kept) is not compared."""
    changed = [names[key] for key in names if saved.get(key) is not None and given.get(key) is not None
               and saved[key] != given[key]]
    if changed:
        raise MidasError(f"--resume {str(run_dir)!r}: {' and '.join(changed)} differ from those the run was started"
                         " with: expected the same inputs to continue it (or a new run with --out).")


def as_json(data: Any) -> Any:
    """``data`` as it reads back from a JSON file (tuples become lists), for comparisons with a saved record."""
    return json.loads(json.dumps(data))
