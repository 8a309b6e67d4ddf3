"""Configuration dataclasses and the named presets.

Every hyperparameter lives here, once. The ``paper`` preset holds the values of the paper's tables (cited per field);
the ``cpu`` preset is ``paper`` with named overrides for 2 CPU cores, each justified where it is made. Nothing else in
midas hard-codes a hyperparameter.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from midas.errors import MidasError


@dataclass(frozen=True)
class EnvConfig:
    """The chunked MDP (paper appendix "Action chunking")."""

    chunk_size: int = 10
    """C: primitive actions per chunk, executed open-loop (PARL table: action chunk length 10)."""
    max_episode_steps: int = 500
    """Primitive-step limit of an episode; reaching it truncates (paper: horizon of 500 environment steps)."""
    gamma: float = 0.999
    """Per primitive step discount; a chunk of n steps bootstraps with gamma**n (PARL table: 0.999)."""


@dataclass(frozen=True)
class ReplayConfig:
    """Replay and success buffers (paper appendix "Success Buffer")."""

    capacity: int = 1_000_000
    """|B|_max, chunk transitions in the main buffer. The paper does not state it; 1M never evicts in a run here."""
    success_ratio: float = 0.2
    """rho_succ: fraction of each batch drawn from the success buffer (PARL table: 0.20)."""
    success_min_size: int = 20
    """The success buffer joins the mixture once it holds this many transitions (PARL table: 20)."""
    batch_size: int = 64
    """Transitions per actor or critic batch (PARL table: 64)."""

    @property
    def success_capacity(self) -> int:
        """max(10,000, 0.5 |B|_max), as the "Success Buffer" appendix sets it."""
        return max(10_000, self.capacity // 2)


@dataclass(frozen=True)
class Config:
    """Everything a midas run is configured by; saved as JSON in every run folder."""

    preset: str = "paper"
    env: EnvConfig = field(default_factory=EnvConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        """Rebuild a config from :meth:`to_dict` output; unknown keys are an error, missing ones take defaults."""
        sections = {f.name: f.type for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key not in sections:
                raise MidasError(f"Unknown config section {key!r}: expected one of {sorted(sections)}.")
            if key == "preset":
                kwargs[key] = value
                continue
            section_cls = {"env": EnvConfig, "replay": ReplayConfig}[key]
            known = {f.name for f in dataclasses.fields(section_cls)}
            unknown = set(value) - known
            if unknown:
                raise MidasError(f"Unknown field(s) {sorted(unknown)} in config section {key!r}: expected {sorted(known)}.")
            kwargs[key] = section_cls(**value)
        return cls(**kwargs)


def paper_preset() -> Config:
    """Every value as the paper's tables give it."""
    return Config(preset="paper")


def cpu_preset() -> Config:
    """The paper preset sized for 2 CPU cores. The chunked MDP and the buffers need no change on a CPU."""
    return dataclasses.replace(paper_preset(), preset="cpu")


PRESETS = {"paper": paper_preset, "cpu": cpu_preset}


def get_preset(name: str) -> Config:
    """Return the preset called ``name``."""
    if name not in PRESETS:
        raise MidasError(f"Unknown preset {name!r}: expected one of {sorted(PRESETS)}.")
    return PRESETS[name]()
