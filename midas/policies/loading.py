"""Load any midas policy folder through a registry keyed by its ``config.json`` type; with no path, the shipped
generalist.

Every policy folder says what it is in its config.json (``type``, ``midas.policies.folders``); ``LOADERS`` maps each
type to the function that loads it, named ``module:function`` and imported only when a folder of that type is loaded
(Stage I's needs peft, Stage II's the agents). The generalist's and Stage I's loaders are in this layer; Stage II's
(``midas.algos.stage2_policy``) is the one above it, named here so that any run folder loads (tests/test_imports.py
allows that one reference by name). An external policy registers its own type with :func:`register_loader`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from midas.errors import MidasError
from midas.policies.folders import (DEFAULT_GENERALIST, GENERALIST_TYPE, RUN_POLICIES, STAGE1_TYPE, STAGE2_TYPE,
                                    WEIGHTS_SHA256, check_weights, policy_folder, policy_meta, weights_record)

LOADERS: dict[str, str | Callable[[Path], Any]] = {
    GENERALIST_TYPE: "midas.policies.generalist.model:GeneralistPolicy.load",
    STAGE1_TYPE: "midas.policies.stage1_policy:load_stage1",
    STAGE2_TYPE: "midas.algos.stage2_policy:load_stage2",
}
"""Policy type -> its loader (``module:function``, or the function itself), which takes the policy folder."""


def register_loader(kind: str, loader: str | Callable[[Path], Any]) -> None:
    """Make folders whose config.json says ``"type": kind`` loadable by :func:`load_policy` (an external policy)."""
    LOADERS[kind] = loader


def load_policy(path: str | Path | None = None):
    """The policy of a folder (or run folder) by its type's loader; ``source_folder`` records where it came from, so
    that what is built on it (a Stage II run) can name its base."""
    folder = policy_folder(path)
    kind = policy_meta(path).get("type")
    if kind is None:  # a run's own config.json (an unfinished midas rl run has no policy/ yet)
        raise MidasError(f"{str(folder / 'config.json')!r} names no policy type: expected a policy folder, or a run"
                         " folder of midas pretrain, bc, rl, adapt or filtered-bc that has finished.")
    if not isinstance(kind, str) or kind not in LOADERS:
        raise MidasError(f"{str(folder)!r} holds a policy of type {kind!r}: expected one of {sorted(LOADERS)}.")
    policy = _resolve(LOADERS[kind])(folder)
    policy.source_folder = folder.resolve()
    return policy


def _resolve(loader: str | Callable[[Path], Any]) -> Callable[[Path], Any]:
    if callable(loader):
        return loader
    module, _, name = loader.partition(":")
    target: Any = importlib.import_module(module)
    for part in name.split("."):
        target = getattr(target, part)
    return target


__all__ = ["DEFAULT_GENERALIST", "GENERALIST_TYPE", "LOADERS", "RUN_POLICIES", "STAGE1_TYPE", "STAGE2_TYPE",
           "WEIGHTS_SHA256", "check_weights", "load_policy", "policy_folder", "policy_meta", "register_loader",
           "weights_record"]
