"""Episodes in memory and on disk (LeRobotDataset v3.0 layout, parquet through pyarrow).

On disk a dataset is a folder::

    meta/info.json                                 format, fps, features (dtype, shape), totals, midas block
    meta/stats.json                                per-feature mean/std/min/max
    meta/tasks.parquet                             task_index -> instruction
    meta/episodes/chunk-000/file-000.parquet       one row per episode: length, frame range, midas/* metadata
    data/chunk-000/file-000.parquet                one row per primitive step

Frame ``t`` of an episode holds ``observation.state`` (the 39-d state before action t), ``action``, and the outcome of
the action: ``next.reward`` (sparse: 0 on the step that reaches success, -1 otherwise), ``next.success`` and
``next.done``. The state after the last action is kept in the episode row (``midas/final_state``) so that the last
transition has its next state. See ``docs/data_format.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from midas.errors import MidasError
from midas.io import atomic_directory, atomic_write_json

CODEBASE_VERSION = "v3.0"
FORMAT_VERSION = 1
FPS = 80  # Meta-World steps at 80 Hz (frame_skip 5 x 2.5 ms).
DATA_FILE = "data/chunk-000/file-000.parquet"
EPISODES_FILE = "meta/episodes/chunk-000/file-000.parquet"
TASKS_FILE = "meta/tasks.parquet"


@dataclass
class Episode:
    """One episode of primitive steps. ``states`` has one more row than ``actions``: the final state."""

    task: str
    instruction: str
    states: np.ndarray  # [T + 1, S] float32
    actions: np.ndarray  # [T, A] float32
    successes: np.ndarray  # [T] bool: success reached after action t
    reset: dict[str, Any] = field(default_factory=dict)  # the reset distribution it was drawn from
    config: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the Meta-World configuration (rand_vec)
    seed: int = 0
    source: str = "unknown"  # scripted_expert | rollout | ...

    def __post_init__(self) -> None:
        self.states = np.asarray(self.states, dtype=np.float32)
        self.actions = np.asarray(self.actions, dtype=np.float32)
        self.successes = np.asarray(self.successes, dtype=bool)
        self.config = np.asarray(self.config, dtype=np.float64)
        validate_episode(self)

    @property
    def length(self) -> int:
        return len(self.actions)

    @property
    def success(self) -> bool:
        return bool(self.successes.any())

    @property
    def rewards(self) -> np.ndarray:
        """Sparse per-step reward: 0 on a step that reaches success, -1 otherwise."""
        return np.where(self.successes, 0.0, -1.0).astype(np.float32)


def validate_episode(episode: Episode, where: str = "episode") -> None:
    """Check shapes and values; raise a MidasError naming ``where`` and what was expected."""
    states, actions, successes = episode.states, episode.actions, episode.successes
    if actions.ndim != 2 or len(actions) == 0:
        raise MidasError(f"{where}: actions have shape {actions.shape}: expected [T, A] with T >= 1.")
    if states.ndim != 2 or states.shape[0] != actions.shape[0] + 1:
        raise MidasError(f"{where}: states have shape {states.shape}: expected [T + 1, S] with T = {len(actions)}.")
    if successes.shape != (len(actions),):
        raise MidasError(f"{where}: success flags have shape {successes.shape}: expected [{len(actions)}].")
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(actions))):
        raise MidasError(f"{where}: states or actions contain NaN or infinite values: expected finite numbers.")


# -- writing ------------------------------------------------------------------------------------------------------------
def _list_column(values: np.ndarray, dtype: pa.DataType) -> pa.Array:
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), type=dtype), values.shape[1])


def _feature_stats(values: np.ndarray) -> dict[str, list[float]]:
    return {
        "mean": values.mean(0).tolist(),
        "std": values.std(0).tolist(),
        "min": values.min(0).tolist(),
        "max": values.max(0).tolist(),
        "count": [int(len(values))],
    }


def write_episodes(path: str | Path, episodes: list[Episode], overwrite: bool = False, extra_info: dict | None = None) -> Path:
    """Write ``episodes`` as one dataset folder, atomically (nothing appears at ``path`` unless all of it is written)."""
    if not episodes:
        raise MidasError("No episodes to write: expected at least one.")
    state_dim, action_dim = episodes[0].states.shape[1], episodes[0].actions.shape[1]
    for i, ep in enumerate(episodes):
        validate_episode(ep, f"episode {i}")
        if ep.states.shape[1] != state_dim or ep.actions.shape[1] != action_dim:
            raise MidasError(f"episode {i}: state/action sizes {ep.states.shape[1]}/{ep.actions.shape[1]}:"
                             f" expected {state_dim}/{action_dim} like episode 0.")
    instructions = sorted({ep.instruction for ep in episodes})
    task_index = {text: i for i, text in enumerate(instructions)}

    lengths = np.array([ep.length for ep in episodes])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    states = np.concatenate([ep.states[:-1] for ep in episodes])
    actions = np.concatenate([ep.actions for ep in episodes])
    successes = np.concatenate([ep.successes for ep in episodes])
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    episode_index = np.repeat(np.arange(len(episodes)), lengths)
    done = np.zeros(len(actions), dtype=bool)
    done[starts + lengths - 1] = True
    data = pa.table({
        "observation.state": _list_column(states, pa.float32()),
        "action": _list_column(actions, pa.float32()),
        "next.reward": pa.array(np.where(successes, 0.0, -1.0).astype(np.float32)),
        "next.success": pa.array(successes),
        "next.done": pa.array(done),
        "timestamp": pa.array((frame_index / FPS).astype(np.float32)),
        "frame_index": pa.array(frame_index.astype(np.int64)),
        "episode_index": pa.array(episode_index.astype(np.int64)),
        "index": pa.array(np.arange(len(actions), dtype=np.int64)),
        "task_index": pa.array(np.repeat([task_index[ep.instruction] for ep in episodes], lengths).astype(np.int64)),
    })
    meta_episodes = pa.table({
        "episode_index": pa.array(np.arange(len(episodes), dtype=np.int64)),
        "tasks": pa.array([[ep.instruction] for ep in episodes], type=pa.list_(pa.string())),
        "length": pa.array(lengths.astype(np.int64)),
        "dataset_from_index": pa.array(starts.astype(np.int64)),
        "dataset_to_index": pa.array((starts + lengths).astype(np.int64)),
        "data/chunk_index": pa.array(np.zeros(len(episodes), dtype=np.int64)),
        "data/file_index": pa.array(np.zeros(len(episodes), dtype=np.int64)),
        "midas/task": pa.array([ep.task for ep in episodes]),
        "midas/success": pa.array([ep.success for ep in episodes]),
        "midas/seed": pa.array([int(ep.seed) for ep in episodes], type=pa.int64()),
        "midas/source": pa.array([ep.source for ep in episodes]),
        "midas/reset": pa.array([json.dumps(ep.reset, sort_keys=True) for ep in episodes]),
        "midas/config": pa.array([ep.config.tolist() for ep in episodes], type=pa.list_(pa.float64())),
        "midas/final_state": _list_column(np.stack([ep.states[-1] for ep in episodes]), pa.float32()),
    })
    tasks = pa.table({"task_index": pa.array(np.arange(len(instructions), dtype=np.int64)), "task": pa.array(instructions)})
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "sawyer",
        "fps": FPS,
        "total_episodes": len(episodes),
        "total_frames": int(lengths.sum()),
        "total_tasks": len(instructions),
        "chunks_size": 1000,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": None,
        "features": {
            "observation.state": {"dtype": "float32", "shape": [state_dim], "names": None},
            "action": {"dtype": "float32", "shape": [action_dim], "names": ["dx", "dy", "dz", "gripper"]},
            "next.reward": {"dtype": "float32", "shape": [1], "names": None},
            "next.success": {"dtype": "bool", "shape": [1], "names": None},
            "next.done": {"dtype": "bool", "shape": [1], "names": None},
            "timestamp": {"dtype": "float32", "shape": [1], "names": None},
            "frame_index": {"dtype": "int64", "shape": [1], "names": None},
            "episode_index": {"dtype": "int64", "shape": [1], "names": None},
            "index": {"dtype": "int64", "shape": [1], "names": None},
            "task_index": {"dtype": "int64", "shape": [1], "names": None},
        },
        "midas": {"format_version": FORMAT_VERSION, "env": "metaworld-v3", **(extra_info or {})},
    }
    stats = {"observation.state": _feature_stats(states), "action": _feature_stats(actions)}
    with atomic_directory(Path(path), overwrite=overwrite) as tmp:
        for rel in (DATA_FILE, EPISODES_FILE):
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(data, tmp / DATA_FILE)
        pq.write_table(meta_episodes, tmp / EPISODES_FILE)
        pq.write_table(tasks, tmp / TASKS_FILE)
        atomic_write_json(tmp / "meta" / "info.json", info)
        atomic_write_json(tmp / "meta" / "stats.json", stats)
    return Path(path)


# -- reading ------------------------------------------------------------------------------------------------------------
_DATA_COLUMNS = ("observation.state", "action", "next.success", "episode_index", "frame_index")
_EPISODE_COLUMNS = ("episode_index", "tasks", "length", "dataset_from_index", "dataset_to_index", "midas/task",
                    "midas/seed", "midas/source", "midas/reset", "midas/config", "midas/final_state")


def _read_table(root: Path, rel: str, columns: tuple[str, ...]) -> pa.Table:
    file = root / rel
    if not file.is_file():
        raise MidasError(f"Dataset {str(root)!r} has no {rel}: expected a midas/LeRobot v3.0 dataset folder.")
    try:
        table = pq.read_table(file)
    except (pa.ArrowException, OSError) as error:
        raise MidasError(f"Cannot read {str(file)!r} ({error}): expected a parquet file.") from None
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise MidasError(f"{str(file)!r} lacks the column(s) {missing}: expected {list(columns)}.")
    return table


def _matrix(table: pa.Table, column: str, width: int, file: str) -> np.ndarray:
    values = table.column(column).to_pylist()
    try:
        matrix = np.asarray(values, dtype=np.float32)
    except (TypeError, ValueError):
        matrix = np.zeros((0,))
    if matrix.ndim != 2 or matrix.shape[1] != width:
        raise MidasError(f"{file}: column {column!r} does not hold vectors of length {width}: expected shape [N, {width}].")
    return matrix


def read_info(path: str | Path) -> dict[str, Any]:
    """Read and check ``meta/info.json`` of a dataset."""
    root = Path(path)
    if not root.is_dir():
        raise MidasError(f"Dataset folder {str(root)!r} does not exist: expected a folder written by `midas demos`.")
    info_file = root / "meta" / "info.json"
    try:
        info = json.loads(info_file.read_text())
    except FileNotFoundError:
        raise MidasError(f"Dataset {str(root)!r} has no meta/info.json: expected a midas/LeRobot v3.0 dataset folder.") from None
    except json.JSONDecodeError as error:
        raise MidasError(f"{str(info_file)!r} is not valid JSON ({error.msg} at line {error.lineno}).") from None
    except (OSError, UnicodeDecodeError) as error:
        raise MidasError(f"Cannot read {str(info_file)!r} ({error}): expected a UTF-8 JSON file.") from None
    if not isinstance(info, dict) or not isinstance(info.get("midas"), dict) or not isinstance(info.get("features"), dict):
        raise MidasError(f"{str(info_file)!r} is not a dataset description: expected a JSON object with 'features' and"
                         " 'midas' objects.")
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise MidasError(f"{str(info_file)!r} has codebase_version {info.get('codebase_version')!r}: expected {CODEBASE_VERSION!r}.")
    version = (info.get("midas") or {}).get("format_version")
    if version != FORMAT_VERSION:
        raise MidasError(f"{str(info_file)!r} has midas format_version {version!r}: expected {FORMAT_VERSION}.")
    features = info.get("features") or {}
    for key in ("observation.state", "action"):
        shape = (features.get(key) or {}).get("shape")
        if not (isinstance(shape, list) and len(shape) == 1 and isinstance(shape[0], int) and shape[0] > 0):
            raise MidasError(f"{str(info_file)!r}: feature {key!r} has shape {shape!r}: expected [n] with n > 0.")
    return info


def read_episodes(path: str | Path) -> list[Episode]:
    """Read a dataset folder, validating its schema, shapes and frame ranges."""
    root = Path(path)
    info = read_info(root)
    state_dim = info["features"]["observation.state"]["shape"][0]
    action_dim = info["features"]["action"]["shape"][0]
    data = _read_table(root, DATA_FILE, _DATA_COLUMNS)
    meta = _read_table(root, EPISODES_FILE, _EPISODE_COLUMNS)
    data_file, meta_file = str(root / DATA_FILE), str(root / EPISODES_FILE)
    states = _matrix(data, "observation.state", state_dim, data_file)
    actions = _matrix(data, "action", action_dim, data_file)
    successes = np.asarray(data.column("next.success").to_pylist(), dtype=bool)
    episode_column = np.asarray(data.column("episode_index").to_pylist())
    final_states = _matrix(meta, "midas/final_state", state_dim, meta_file)
    rows = meta.to_pylist()
    if info.get("total_episodes") != len(rows) or info.get("total_frames") != len(actions):
        raise MidasError(f"{str(root)!r}: info.json counts {info.get('total_episodes')} episodes and"
                         f" {info.get('total_frames')} frames: expected {len(rows)} and {len(actions)} as in the parquet files.")
    episodes = []
    for i, row in enumerate(rows):
        lo, hi = row["dataset_from_index"], row["dataset_to_index"]
        if not all(isinstance(row[k], int) for k in ("dataset_from_index", "dataset_to_index", "length", "episode_index")):
            raise MidasError(f"{meta_file}: episode row {i} has missing frame indices: expected integers.")
        if not (0 <= lo < hi <= len(actions)) or hi - lo != row["length"] or np.any(episode_column[lo:hi] != row["episode_index"]):
            raise MidasError(f"{meta_file}: episode {row['episode_index']} has frame range [{lo}, {hi}) and length"
                             f" {row['length']}: expected a range of that length whose frames carry its episode_index.")
        try:
            reset = json.loads(row["midas/reset"])
            if not isinstance(reset, dict) or not row["tasks"]:
                raise TypeError
        except (json.JSONDecodeError, TypeError):
            raise MidasError(f"{meta_file}: episode {row['episode_index']} has a malformed midas/reset or no task:"
                             " expected a JSON object and one instruction.") from None
        try:
            episode = Episode(
                task=row["midas/task"],
                instruction=row["tasks"][0],
                states=np.concatenate([states[lo:hi], final_states[i : i + 1]]),
                actions=actions[lo:hi],
                successes=successes[lo:hi],
                reset=reset,
                config=np.asarray(row["midas/config"], dtype=np.float64),
                seed=int(row["midas/seed"]),
                source=row["midas/source"],
            )
        except MidasError as error:
            raise MidasError(f"{data_file}: {error}") from None
        episodes.append(episode)
    return episodes
