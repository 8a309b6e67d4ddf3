"""Chunk-level replay: the main buffer B, the success buffer B_succ, and success-balanced sampling.

Paper appendix "Success Buffer": both buffers start with every demonstration transition; after each episode its
transitions go to B, and to B_succ too if it succeeded; each batch draws the fraction rho_succ from B_succ (64 at 0.2:
51 from B, 13 from B_succ) once B_succ holds its minimum size, and everything from B before that.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from midas.config import EnvConfig, ReplayConfig
from midas.data.episodes import Episode
from midas.errors import MidasError, reason
from midas.io import atomic_write_json

FieldSpec = dict[str, tuple[tuple[int, ...], str]]  # name -> (shape of one transition, numpy dtype name)


def chunk_transition_spec(state_dim: int, chunk_size: int, action_dim: int) -> FieldSpec:
    """The fields of one chunk transition (s, a[C, A], r, s', terminal, steps, discount)."""
    return {
        "state": ((state_dim,), "float32"),
        "chunk": ((chunk_size, action_dim), "float32"),
        "reward": ((), "float32"),
        "next_state": ((state_dim,), "float32"),
        "terminal": ((), "float32"),  # 1 only on success; a time-limit truncation keeps bootstrapping
        "steps": ((), "int32"),  # primitive actions executed (< C when success came mid-chunk)
        "discount": ((), "float32"),  # gamma ** steps
    }


def episode_to_chunks(episode: Episode, env_config: EnvConfig, stride: int | None = None) -> dict[str, np.ndarray]:
    """Cut an episode of primitive steps into chunk transitions of C consecutive actions.

    Chunk k covers steps [k s, min(k s + C, T)) for the stride s (default C: consecutive, non-overlapping chunks, as the
    episode was executed; 1: a window at every step, each a valid transition of the chunked MDP since the chunk is run
    open-loop); a short chunk at the end is padded by repeating its last action (never executed: ``steps`` says how many
    were). Rewards follow the chunked MDP: -1 per chunk, 0 for a chunk whose steps reach success.
    """
    c, gamma = env_config.chunk_size, env_config.gamma
    stride = c if stride is None else stride
    if stride < 1:
        raise ValueError(f"Chunk stride {stride}: expected a positive number of steps.")
    # The chunked MDP ends at the first success; anything recorded after it is not part of the episode.
    length = int(np.argmax(episode.successes)) + 1 if episode.success else episode.length
    starts = np.arange(0, length, stride)
    ends = np.minimum(starts + c, length)
    chunks = np.empty((len(starts), c, episode.actions.shape[1]), dtype=np.float32)
    for i, (lo, hi) in enumerate(zip(starts, ends)):
        chunks[i, : hi - lo] = episode.actions[lo:hi]
        chunks[i, hi - lo :] = episode.actions[hi - 1]
    success = np.array([episode.successes[lo:hi].any() for lo, hi in zip(starts, ends)])
    steps = (ends - starts).astype(np.int32)
    return {
        "state": episode.states[starts],
        "chunk": chunks,
        "reward": np.where(success, 0.0, -1.0).astype(np.float32),
        "next_state": episode.states[ends],
        "terminal": success.astype(np.float32),
        "steps": steps,
        "discount": (gamma ** steps.astype(np.float64)).astype(np.float32),
    }


def returns_to_go(reward: np.ndarray, discount: np.ndarray) -> np.ndarray:
    """Discounted return from each chunk of one episode to its end, G_t = r_t + discount_t G_{t+1} (0 after the last
    chunk: a success ends the episode; a truncated episode's return is what was observed)."""
    out = np.zeros(len(reward), dtype=np.float32)
    running = 0.0
    for t in range(len(reward) - 1, -1, -1):
        running = float(reward[t]) + float(discount[t]) * running
        out[t] = running
    return out


class TransitionBuffer:
    """A ring buffer of transitions stored as one numpy array per field, grown on demand up to ``capacity``."""

    def __init__(self, capacity: int, spec: FieldSpec):
        if capacity <= 0:
            raise MidasError(f"Buffer capacity is {capacity}: expected a positive integer.")
        self.capacity = capacity
        self.spec = spec
        self._arrays = {name: np.zeros((0, *shape), dtype=dtype) for name, (shape, dtype) in spec.items()}
        self._size = 0
        self._next = 0  # write position once the buffer is full

    def __len__(self) -> int:
        return self._size

    def _grow(self, needed: int) -> None:
        allocated = len(next(iter(self._arrays.values())))
        if needed <= allocated:
            return
        new = min(self.capacity, max(needed, 2 * allocated, 1024))
        for name, array in self._arrays.items():
            grown = np.zeros((new, *array.shape[1:]), dtype=array.dtype)
            grown[: self._size] = array[: self._size]
            self._arrays[name] = grown

    def add(self, batch: dict[str, np.ndarray]) -> None:
        """Append N transitions (each field an array [N, ...]); the oldest are overwritten once full."""
        if set(batch) != set(self.spec):
            raise MidasError(f"Transition fields {sorted(batch)}: expected exactly {sorted(self.spec)}.")
        n = len(batch["reward"])
        if n == 0:
            return
        for name, (shape, _) in self.spec.items():
            value = np.asarray(batch[name])
            if value.shape != (n, *shape):
                raise MidasError(f"Transition field {name!r} has shape {value.shape}: expected {(n, *shape)}.")
            if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
                raise MidasError(f"Transition field {name!r} contains NaN or infinite values: expected finite numbers.")
        if n > self.capacity:  # only the newest `capacity` survive
            batch = {k: np.asarray(v)[-self.capacity :] for k, v in batch.items()}
            n = self.capacity
        self._grow(min(self.capacity, self._size + n))
        index = (self._next + np.arange(n)) % self.capacity if self._size + n > self.capacity else self._size + np.arange(n)
        for name in self.spec:
            self._arrays[name][index] = batch[name]
        self._size = min(self.capacity, self._size + n)
        self._next = int((index[-1] + 1) % self.capacity)

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """``n`` transitions drawn uniformly with replacement."""
        if self._size == 0:
            raise MidasError("Cannot sample from an empty replay buffer: expected at least one transition.")
        index = rng.integers(0, self._size, size=n)
        return {name: array[index] for name, array in self._arrays.items()}

    def arrays(self) -> dict[str, np.ndarray]:
        """The stored transitions (views, oldest first is not guaranteed once the ring wrapped)."""
        return {name: array[: self._size] for name, array in self._arrays.items()}

    def state(self) -> tuple[dict[str, np.ndarray], dict]:
        return ({k: np.ascontiguousarray(v) for k, v in self.arrays().items()},
                {"capacity": self.capacity, "size": self._size, "next": self._next})

    def load_state(self, arrays: dict[str, np.ndarray], counters: dict) -> None:
        size, position = int(counters["size"]), int(counters["next"])
        if counters["capacity"] != self.capacity or not 0 <= position < self.capacity or not 0 <= size <= self.capacity:
            raise KeyError(f"counters {counters} do not fit a buffer of capacity {self.capacity}")
        for name, (shape, dtype) in self.spec.items():
            if name not in arrays or arrays[name].shape != (size, *shape) or arrays[name].dtype != np.dtype(dtype):
                raise KeyError(f"field {name!r} missing or not of shape {(size, *shape)} and dtype {dtype}")
            if arrays[name].dtype.kind == "f" and not np.all(np.isfinite(arrays[name])):
                raise KeyError(f"field {name!r} holds NaN or infinite values")
        self._arrays = {name: np.asarray(arrays[name]).copy() for name in self.spec}
        self._size, self._next = int(counters["size"]), int(counters["next"])


class SuccessBalancedReplay:
    """The main buffer B and the success buffer B_succ with the paper's mixture sampling."""

    def __init__(self, spec: FieldSpec, config: ReplayConfig):
        if not 0.0 <= config.success_ratio <= 1.0:
            raise MidasError(f"Success ratio {config.success_ratio}: expected a fraction in [0, 1].")
        self.config = config
        self.main = TransitionBuffer(config.capacity, spec)
        self.success = TransitionBuffer(config.success_capacity, spec)

    def add_episode(self, transitions: dict[str, np.ndarray], succeeded: bool) -> None:
        """Algorithm 1, line 14: every transition to B; a successful episode's also to B_succ."""
        self.main.add(transitions)
        if succeeded:
            self.success.add(transitions)

    def split(self, batch_size: int, success_ratio: float | None = None) -> tuple[int, int]:
        """(from B, from B_succ) for one batch: round(rho_succ * batch) from B_succ once it holds its minimum size.

        A given ``success_ratio`` replaces rho_succ and the minimum size (DICE-RL's scheduled offline fraction); an
        empty B_succ, or an empty B, gives everything to the other buffer.
        """
        if success_ratio is None:
            if len(self.success) < max(1, self.config.success_min_size):
                return batch_size, 0
            success_ratio = self.config.success_ratio
        if len(self.success) == 0:
            return batch_size, 0
        if len(self.main) == 0:
            return 0, batch_size
        n_success = int(np.floor(success_ratio * batch_size + 0.5))
        return batch_size - n_success, n_success

    def sample(self, batch_size: int, rng: np.random.Generator,
               success_ratio: float | None = None) -> dict[str, np.ndarray]:
        """A success-balanced batch; ``from_success`` marks the rows drawn from B_succ."""
        n_main, n_success = self.split(batch_size, success_ratio)
        parts = [self.main.sample(n_main, rng)] if n_main else []
        if n_success:
            parts.append(self.success.sample(n_success, rng))
        batch = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        batch["from_success"] = np.concatenate([np.zeros(n_main, bool), np.ones(n_success, bool)])
        return batch

    # -- persistence (safetensors for arrays, JSON for counters; never pickle) ------------------------------------------
    def save(self, folder: str | Path) -> None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        counters = {}
        for name, buffer in (("main", self.main), ("success", self.success)):
            arrays, counters[name] = buffer.state()
            tmp = folder / f".{name}.safetensors.tmp"
            save_file(arrays, str(tmp))
            tmp.replace(folder / f"{name}.safetensors")
        atomic_write_json(folder / "replay.json", counters)

    def load(self, folder: str | Path) -> None:
        folder = Path(folder)
        try:
            counters = json.loads((folder / "replay.json").read_text())
            for name, buffer in (("main", self.main), ("success", self.success)):
                buffer.load_state(load_file(str(folder / f"{name}.safetensors")), counters[name])
        except (OSError, KeyError, ValueError, TypeError, SafetensorError) as error:  # ValueError: bad JSON too
            why = reason(error)
            raise MidasError(f"Replay state in {str(folder)!r} is missing or malformed ({why}): expected main.safetensors,"
                             " success.safetensors and replay.json.") from None


def make_replay(demos: list[Episode], env_config: EnvConfig, replay_config: ReplayConfig) -> SuccessBalancedReplay:
    """B and B_succ, both initialised with every demonstration's chunk transitions."""
    if not demos:
        raise MidasError("No demonstrations given: expected at least one successful episode.")
    spec = chunk_transition_spec(demos[0].states.shape[1], env_config.chunk_size, demos[0].actions.shape[1])
    replay = SuccessBalancedReplay(spec, replay_config)
    for episode in demos:
        if not episode.success:
            raise MidasError(f"A demonstration of {episode.task} (seed {episode.seed}) never succeeds: expected successful demos.")
        transitions = episode_to_chunks(episode, env_config)
        replay.main.add(transitions)
        replay.success.add(transitions)
    return replay
