"""Reset distributions: which object and goal configuration an episode starts from.

A Meta-World configuration is the task's ``rand_vec``: consecutive ``(x, y, z)`` triples for the object(s) and the goal,
bounded by the task's ``_random_reset_space``. A reset distribution draws such a vector from a numpy Generator; the
environment applies it and validates the resulting scene (``midas.envs.metaworld_env``), asking for another draw when
the scene is invalid. Specs on the command line: ``full``, ``fixed[:V]``, ``near:R[:V]`` where ``V`` is the index of one
of Meta-World's 50 fixed task variations (default 0) and ``R`` a radius in metres.
"""

from __future__ import annotations

import functools
import pickle
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from midas.errors import MidasError


class ResetDistribution(Protocol):
    """Draws configurations (``rand_vec``) inside the box ``[low, high]`` of a task's reset space."""

    retry_on_invalid: bool
    """Whether an invalid scene means "draw again" (random distributions) or is an error (a fixed configuration)."""

    def sample(self, low: np.ndarray, high: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...

    def describe(self) -> dict[str, Any]:
        """A JSON-able description, stored with every episode."""
        ...


@dataclass(frozen=True)
class FullReset:
    """The task's full randomization: uniform over its reset space, as Meta-World samples it."""

    retry_on_invalid = True

    def sample(self, low: np.ndarray, high: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(low, high)

    def describe(self) -> dict[str, Any]:
        return {"kind": "full"}


@dataclass(frozen=True)
class FixedReset:
    """Always the same configuration (one task variation)."""

    config: tuple[float, ...]
    retry_on_invalid = False

    def sample(self, low: np.ndarray, high: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return np.asarray(self.config, dtype=np.float64)

    def describe(self) -> dict[str, Any]:
        return {"kind": "fixed", "config": list(self.config)}


@dataclass(frozen=True)
class NearReset:
    """A configuration near ``center``: each object/goal XY displaced uniformly within a disk of radius ``radius``.

    Each ``(x, y, z)`` triple of the configuration gets its own displacement; z is kept. The result is clipped to the
    reset space, which never moves it further from ``center`` (the centre lies inside the box), so the radius holds.
    """

    center: tuple[float, ...]
    radius: float
    retry_on_invalid = True

    def sample(self, low: np.ndarray, high: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        config = np.asarray(self.center, dtype=np.float64).copy()
        if config.shape != low.shape:
            raise MidasError(f"Near-reset centre has {config.size} values: expected {low.size} for this task.")
        for start in range(0, config.size - 1, 3):
            # Uniform in the disk: radius ~ R sqrt(U), angle ~ U[0, 2 pi).
            r = self.radius * np.sqrt(rng.uniform())
            theta = rng.uniform(0.0, 2.0 * np.pi)
            config[start] += r * np.cos(theta)
            config[start + 1] += r * np.sin(theta)
        return np.clip(config, low, high)

    def describe(self) -> dict[str, Any]:
        return {"kind": "near", "radius": self.radius, "center": list(self.center)}


@functools.lru_cache(maxsize=64)
def task_variation(task: str, index: int = 0) -> tuple[float, ...]:
    """The ``rand_vec`` of Meta-World's fixed variation ``index`` of ``task`` (``MT1(task, seed=0).train_tasks``)."""
    import metaworld

    if not 0 <= index < 50:
        raise MidasError(f"Task variation {index} is out of range: expected an index from 0 to 49.")
    benchmark = metaworld.MT1(f"{task}-v3", seed=0)
    # Meta-World encodes a task's data with pickle in memory; this is its own object, not a file midas reads.
    data = pickle.loads(benchmark.train_tasks[index].data)
    return tuple(float(v) for v in data["rand_vec"])


def parse_reset(spec: str, task: str) -> ResetDistribution:
    """Build a reset distribution from a spec: ``full``, ``fixed[:V]`` or ``near:R[:V]`` (R in metres)."""
    parts = spec.strip().split(":")
    kind = parts[0]
    expected = "expected 'full', 'fixed[:V]' or 'near:R[:V]' with R a radius in metres and V a variation from 0 to 49"
    try:
        if kind == "full" and len(parts) == 1:
            return FullReset()
        if kind == "fixed" and len(parts) <= 2:
            index = int(parts[1]) if len(parts) == 2 else 0
            return FixedReset(task_variation(task, index))
        if kind == "near" and len(parts) in (2, 3):
            radius = float(parts[1])
            if not np.isfinite(radius) or radius < 0:
                raise ValueError
            index = int(parts[2]) if len(parts) == 3 else 0
            return NearReset(task_variation(task, index), radius)
    except ValueError:
        pass
    raise MidasError(f"Bad reset spec {spec!r}: {expected}.")


def reset_from_description(description: dict[str, Any]) -> ResetDistribution:
    """Rebuild a distribution from :meth:`describe` output (as stored with an episode)."""
    kind = description.get("kind")
    if kind == "full":
        return FullReset()
    if kind == "fixed":
        return FixedReset(tuple(description["config"]))
    if kind == "near":
        return NearReset(tuple(description["center"]), float(description["radius"]))
    raise MidasError(f"Unknown reset kind {kind!r}: expected 'full', 'fixed' or 'near'.")
