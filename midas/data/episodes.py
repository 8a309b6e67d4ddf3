"""Episodes in memory and on disk (the LeRobotDataset v3.0 layout, parquet through pyarrow).

On disk a dataset is a folder, laid out as LeRobot 0.4.4 writes it (see ``docs/data_format.md``)::

    meta/info.json                                 format, fps, features (dtype, shape), totals, file sizes, midas block
    meta/stats.json                                per-feature min/max/mean/std/count and quantiles q01..q99
    meta/tasks.parquet                             task_index, with the instruction as the (pandas) index
    meta/episodes/chunk-000/file-000.parquet       one row per episode: tasks, length, frame range, files, per-episode
                                                   stats, midas/* metadata
    data/chunk-000/file-000.parquet                one row per primitive step

Frame ``t`` of an episode holds ``observation.state`` (the 39-d state before action t), ``action``, and the outcome of
the action: ``next.reward`` (sparse: 0 on the step that reaches success, -1 otherwise), ``next.success`` and
``next.done``. The state after the last action is kept in the episode row (``midas/final_state``) so that the last
transition has its next state.

The reader also takes a plain LeRobot v3.0 dataset (any number of data and episode files, ``data_path`` honoured):
what only midas writes is optional and has a default (``read_episodes``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from midas.errors import MidasError, reason
from midas.io import atomic_directory, atomic_write_json

CODEBASE_VERSION = "v3.0"
FORMAT_VERSION = 1  # midas's own fields (the midas block, the midas/* columns); unchanged since the first writer
FPS = 80  # Meta-World steps at 80 Hz (frame_skip 5 x 2.5 ms): the fps of a dataset of no known family.
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"  # info.json's data_path, as LeRobot's
DATA_FILE = DATA_PATH.format(chunk_index=0, file_index=0)  # midas writes every frame into this one file
EPISODES_DIR = "meta/episodes"
EPISODES_FILE = f"{EPISODES_DIR}/chunk-000/file-000.parquet"
TASKS_FILE = "meta/tasks.parquet"
TASK_INDEX_COLUMN = "__index_level_0__"  # tasks.parquet: the instruction, stored as pandas stores an unnamed index
# LeRobot's defaults for the keys of info.json that bound its files (midas datasets stay far below them).
CHUNKS_SIZE, DATA_FILES_SIZE_IN_MB, VIDEO_FILES_SIZE_IN_MB = 1000, 100, 200
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}  # the quantiles stats.json holds
ACTION_NAMES = ["dx", "dy", "dz", "gripper"]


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
def _frame_features(episodes: list[Episode], task_index: dict[str, int], fps: int = FPS) -> dict[str, np.ndarray]:
    """Every data column of the episodes' frames, each as [N, D] (D = 1 for a scalar), in info.json's order."""
    lengths = np.array([ep.length for ep in episodes])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    successes = np.concatenate([ep.successes for ep in episodes])
    frame_index = np.concatenate([np.arange(n) for n in lengths]).astype(np.int64)
    done = np.zeros(len(successes), dtype=bool)
    done[starts + lengths - 1] = True
    column = lambda values: np.asarray(values).reshape(len(successes), -1)  # noqa: E731
    return {
        "observation.state": np.concatenate([ep.states[:-1] for ep in episodes]),
        "action": np.concatenate([ep.actions for ep in episodes]),
        "next.reward": column(np.where(successes, 0.0, -1.0).astype(np.float32)),
        "next.success": column(successes),
        "next.done": column(done),
        "timestamp": column((frame_index / fps).astype(np.float32)),
        "frame_index": column(frame_index),
        "episode_index": column(np.repeat(np.arange(len(episodes), dtype=np.int64), lengths)),
        "index": column(np.arange(len(successes), dtype=np.int64)),
        "task_index": column(np.repeat([task_index[ep.instruction] for ep in episodes], lengths).astype(np.int64)),
    }


def _arrow_column(values: np.ndarray) -> pa.Array:
    """A [N, D] column as LeRobot stores a feature: a scalar where its shape is [1], else a fixed-size list."""
    if values.shape[1] == 1:
        return pa.array(values[:, 0])
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def _feature_stats(values: np.ndarray) -> dict[str, list]:
    """min, max, mean, std (population), count and the QUANTILES of ``values`` [N, D], per dimension.

    min and max keep the feature's type (bool, int, float). A quantile q is the smallest value whose empirical CDF
    reaches q (the k-th smallest, k = ceil(q N)): exact, where LeRobot estimates the same point from a histogram."""
    wide = values.astype(np.float64)
    stats = {"min": values.min(0).tolist(), "max": values.max(0).tolist(), "mean": wide.mean(0).tolist(),
             "std": wide.std(0).tolist(), "count": [int(len(values))]}
    quantiles = np.quantile(wide, list(QUANTILES.values()), axis=0, method="inverted_cdf")  # [Q, D]
    stats.update({key: per_dimension.tolist() for key, per_dimension in zip(QUANTILES, quantiles)})
    return stats


def _stats_type(stat: str, values: np.ndarray) -> pa.DataType:
    """The arrow type of one per-episode statistic (a list, one entry per dimension) in the episodes file."""
    if stat == "count":
        return pa.list_(pa.int64())
    if stat in ("min", "max") and values.dtype.kind in "bi":
        return pa.list_(pa.bool_() if values.dtype.kind == "b" else pa.int64())
    return pa.list_(pa.float64())


def _tasks_table(instructions: list[str]) -> pa.Table:
    """tasks.parquet: ``task_index`` and the instruction in the column that pandas reads back as the frame's index
    (the pandas metadata below says so), which is how LeRobot looks a task up (``tasks.loc[instruction]``)."""
    table = pa.table({"task_index": pa.array(np.arange(len(instructions), dtype=np.int64)),
                      TASK_INDEX_COLUMN: pa.array(instructions, type=pa.string())})
    from midas import __version__

    pandas_metadata = {
        "index_columns": [TASK_INDEX_COLUMN],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
                     "metadata": None},
                    {"name": None, "field_name": TASK_INDEX_COLUMN, "pandas_type": "unicode", "numpy_type": "object",
                     "metadata": None}],
        "attributes": {},
        "creator": {"library": "midas", "version": __version__},
        "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_metadata)})


def write_episodes(path: str | Path, episodes: list[Episode], overwrite: bool = False, extra_info: dict | None = None) -> Path:
    """Write ``episodes`` as one dataset folder, atomically (nothing appears at ``path`` unless all of it is written).

    info.json's ``robot_type``, ``fps`` and midas ``env`` are those of the environment family the episodes' tasks
    belong to (Meta-World: sawyer at 80 Hz; LIBERO: panda at 20 Hz); episodes of tasks no family has get the
    Meta-World labels, as every dataset did before the families had their own."""
    if not episodes:
        raise MidasError("No episodes to write: expected at least one.")
    state_dim, action_dim = episodes[0].states.shape[1], episodes[0].actions.shape[1]
    for i, ep in enumerate(episodes):
        validate_episode(ep, f"episode {i}")
        if ep.states.shape[1] != state_dim or ep.actions.shape[1] != action_dim:
            raise MidasError(f"episode {i}: state/action sizes {ep.states.shape[1]}/{ep.actions.shape[1]}:"
                             f" expected {state_dim}/{action_dim} like episode 0.")
    instructions = list(dict.fromkeys(ep.instruction for ep in episodes))  # task_index in order of first appearance
    task_index = {text: i for i, text in enumerate(instructions)}
    robot_type, fps, env_label = _family_labels([ep.task for ep in episodes])
    features = _frame_features(episodes, task_index, fps)

    lengths = np.array([ep.length for ep in episodes])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    data = pa.table({name: _arrow_column(values) for name, values in features.items()})
    zeros = pa.array(np.zeros(len(episodes), dtype=np.int64))
    meta_columns = {
        "episode_index": pa.array(np.arange(len(episodes), dtype=np.int64)),
        "tasks": pa.array([[ep.instruction] for ep in episodes], type=pa.list_(pa.string())),
        "length": pa.array(lengths.astype(np.int64)),
        "data/chunk_index": zeros,
        "data/file_index": zeros,
        "dataset_from_index": pa.array(starts.astype(np.int64)),
        "dataset_to_index": pa.array((starts + lengths).astype(np.int64)),
    }
    for name, values in features.items():  # per-episode statistics, as LeRobot keeps them beside each episode
        per_episode = [_feature_stats(values[lo:lo + n]) for lo, n in zip(starts, lengths)]
        for stat in per_episode[0]:
            meta_columns[f"stats/{name}/{stat}"] = pa.array([s[stat] for s in per_episode], type=_stats_type(stat, values))
    meta_columns |= {
        "meta/episodes/chunk_index": zeros,
        "meta/episodes/file_index": zeros,
        "midas/task": pa.array([ep.task for ep in episodes], type=pa.string()),
        "midas/success": pa.array([ep.success for ep in episodes]),
        "midas/seed": pa.array([int(ep.seed) for ep in episodes], type=pa.int64()),
        "midas/source": pa.array([ep.source for ep in episodes], type=pa.string()),
        "midas/reset": pa.array([json.dumps(ep.reset, sort_keys=True) for ep in episodes], type=pa.string()),
        "midas/config": pa.array([ep.config.tolist() for ep in episodes], type=pa.list_(pa.float64())),
        "midas/final_state": _arrow_column(np.stack([ep.states[-1] for ep in episodes])),
    }
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(episodes),
        "total_frames": int(lengths.sum()),
        "total_tasks": len(instructions),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": {name: {"dtype": values.dtype.name, "shape": [values.shape[1]], "names": None}
                     for name, values in features.items()},
        "midas": {"format_version": FORMAT_VERSION, "env": env_label, **(extra_info or {})},
    }
    if action_dim == len(ACTION_NAMES):
        info["features"]["action"]["names"] = ACTION_NAMES
    stats = {name: _feature_stats(values) for name, values in features.items()}
    with atomic_directory(Path(path), overwrite=overwrite) as tmp:
        for rel in (DATA_FILE, EPISODES_FILE):
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(data, tmp / DATA_FILE)
        pq.write_table(pa.table(meta_columns), tmp / EPISODES_FILE)
        pq.write_table(_tasks_table(instructions), tmp / TASKS_FILE)
        atomic_write_json(tmp / "meta" / "info.json", info)
        atomic_write_json(tmp / "meta" / "stats.json", stats)
    return Path(path)


def _family_labels(tasks: list[str]) -> tuple[str | None, int, str]:
    """(robot_type, fps, env label) of the one family ``tasks`` belong to; Meta-World's where none is found."""
    from midas.envs.registry import tasks_family  # here: the environments import this module

    try:
        family = tasks_family(list(dict.fromkeys(tasks)))
    except MidasError:
        return "sawyer", FPS, "metaworld-v3"
    return family.robot_type, family.fps or FPS, family.dataset_env or family.name


# -- reading ------------------------------------------------------------------------------------------------------------
_DATA_COLUMNS = ("observation.state", "action", "episode_index", "frame_index")
_EPISODE_COLUMNS = ("episode_index", "tasks", "length", "dataset_from_index", "dataset_to_index")
UNKNOWN_SEED = -1  # the seed of an episode that does not record one (a dataset written by LeRobot)


def _read_table(root: Path, rel: str, columns: tuple[str, ...], what: str = "a midas/LeRobot v3.0 dataset folder") -> pa.Table:
    file = root / rel
    if not file.is_file():
        raise MidasError(f"Dataset {str(root)!r} has no {rel}: expected {what}.")
    try:
        table = pq.read_table(file)
        names = table.column_names
    except (pa.ArrowException, OSError, ValueError) as error:  # ValueError: names that are not UTF-8
        raise MidasError(f"Cannot read {str(file)!r} ({reason(error)}): expected a parquet file.") from None
    missing = [c for c in columns if c not in names]
    if missing:
        raise MidasError(f"{str(file)!r} lacks the column(s) {missing}: expected {list(columns)}.")
    return table


def _vectors(table: pa.Table, column: str, width: int, file: str, dtype: Any = np.float32) -> np.ndarray:
    """Column ``column`` as an array [N, width]: fixed-size or variable lists of that length, or scalars if width is 1."""
    array = table.column(column).combine_chunks()
    kind = array.type
    wrong = MidasError(f"{file}: column {column!r} does not hold vectors of length {width}: expected shape [N, {width}].")
    if array.null_count:
        raise wrong
    if pa.types.is_fixed_size_list(kind):
        if kind.list_size != width:
            raise wrong
        values = array.flatten()
    elif pa.types.is_list(kind) or pa.types.is_large_list(kind):
        if np.any(np.diff(np.asarray(array.offsets)) != width):
            raise wrong
        values = array.flatten()
    elif width == 1 and (pa.types.is_floating(kind) or pa.types.is_integer(kind) or pa.types.is_boolean(kind)):
        values = array
    else:
        raise wrong
    try:
        return np.asarray(values.to_numpy(zero_copy_only=False), dtype=dtype).reshape(len(array), width)
    except (pa.ArrowException, TypeError, ValueError):
        raise wrong from None


def read_info(path: str | Path) -> dict[str, Any]:
    """Read and check ``meta/info.json`` of a dataset (written by midas, or by LeRobot: the midas block is optional)."""
    root = Path(path)
    if not root.is_dir():
        raise MidasError(f"Dataset folder {str(root)!r} does not exist: expected a folder written by `midas demos`"
                         " (or a LeRobot v3.0 dataset).")
    info_file = root / "meta" / "info.json"
    try:
        info = json.loads(info_file.read_text())
    except FileNotFoundError:
        raise MidasError(f"Dataset {str(root)!r} has no meta/info.json: expected a midas/LeRobot v3.0 dataset folder.") from None
    except json.JSONDecodeError as error:
        raise MidasError(f"{str(info_file)!r} is not valid JSON ({error.msg} at line {error.lineno}).") from None
    except (OSError, UnicodeDecodeError) as error:
        raise MidasError(f"Cannot read {str(info_file)!r} ({reason(error)}): expected a UTF-8 JSON file.") from None
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict) or not isinstance(info.get("midas", {}), dict):
        raise MidasError(f"{str(info_file)!r} is not a dataset description: expected a JSON object with a 'features'"
                         " object (and, if written by midas, a 'midas' object).")
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise MidasError(f"{str(info_file)!r} has codebase_version {info.get('codebase_version')!r}: expected {CODEBASE_VERSION!r}.")
    if "midas" in info and info["midas"].get("format_version") != FORMAT_VERSION:
        raise MidasError(f"{str(info_file)!r} has midas format_version {info['midas'].get('format_version')!r}:"
                         f" expected {FORMAT_VERSION}.")
    features = info["features"]
    for key in ("observation.state", "action"):
        if key not in features:
            raise MidasError(f"{str(info_file)!r} has no feature {key!r}: expected the state and the action as 1-D"
                             " features (observation.state and action).")
        shape = features[key].get("shape") if isinstance(features[key], dict) else None
        if not (isinstance(shape, list) and len(shape) == 1 and isinstance(shape[0], int) and shape[0] > 0):
            raise MidasError(f"{str(info_file)!r}: feature {key!r} has shape {shape!r}: expected [n] with n > 0.")
    data_path = info.get("data_path", DATA_PATH)
    try:
        if not isinstance(data_path, str):
            raise TypeError
        data_path.format(chunk_index=0, file_index=0)
    except (KeyError, IndexError, ValueError, TypeError):
        raise MidasError(f"{str(info_file)!r} has data_path {data_path!r}: expected a pattern such as {DATA_PATH!r}"
                         " with {chunk_index} and {file_index}.") from None
    return info


def _episode_rows(root: Path) -> list[tuple[str, dict[str, Any]]]:
    """Every row of every episodes file (meta/episodes/chunk-*/file-*.parquet, in path order), with its file's name.

    A column absent from a file (midas/* in rows that LeRobot appended) reads as None."""
    files = sorted((root / EPISODES_DIR).glob("*/*.parquet"))
    if not files:
        raise MidasError(f"Dataset {str(root)!r} has no {EPISODES_FILE}: expected a midas/LeRobot v3.0 dataset folder.")
    rows = []
    for file in files:
        table = _read_table(root, str(file.relative_to(root)), _EPISODE_COLUMNS)
        table = table.select([c for c in table.column_names if not c.startswith("stats/")])  # not needed to read
        rows += [(str(file), row) for row in _python(table, file)]
    return rows


def _read_tasks(root: Path) -> dict[int, str]:
    """task_index -> instruction from meta/tasks.parquet: the instruction is the column that the pandas metadata
    names as the index (LeRobot's layout), or a ``task`` column (midas's first writer)."""
    table = _read_table(root, TASKS_FILE, ("task_index",))
    try:
        index_columns = json.loads((table.schema.metadata or {}).get(b"pandas", b"{}"))["index_columns"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
        index_columns = []  # no pandas metadata (midas's first writer) or none that names an index
    candidates = [c for c in index_columns if isinstance(c, str)] + ["task", TASK_INDEX_COLUMN]
    column = next((c for c in candidates if c in table.column_names), None)
    kind = table.schema.field(column).type if column else None
    file = str(root / TASKS_FILE)
    if kind is None or not (pa.types.is_string(kind) or pa.types.is_large_string(kind)):
        raise MidasError(f"{file} has no instruction column: expected task_index and the instruction strings as the"
                         " index (LeRobot's layout) or a 'task' column.")
    indices, texts = (_python(table.select([name]), file) for name in ("task_index", column))
    indices, texts = [row["task_index"] for row in indices], [row[column] for row in texts]
    if not all(isinstance(i, int) for i in indices) or not all(isinstance(t, str) for t in texts):
        raise MidasError(f"{file} has missing task indices or instructions: expected an integer and a string per row.")
    return dict(zip(indices, texts))


def _python(table: pa.Table, file: str | Path) -> list[dict[str, Any]]:
    """The rows of ``table`` as Python values; a string that is not UTF-8 (a damaged file) is refused by name."""
    try:
        return table.to_pylist()
    except (UnicodeDecodeError, pa.ArrowException, ValueError) as error:
        raise MidasError(f"Cannot read the values in {str(file)!r} ({reason(error)}): expected a parquet file of"
                         " valid UTF-8 strings and numbers.") from None


def _task_name(instruction: str) -> str:
    """The Meta-World task whose instruction or paraphrase is ``instruction`` (case and spacing aside), else the
    instruction itself: the task of an episode that names none (a dataset written by LeRobot)."""
    from midas.envs.tasks import TASKS  # only for such episodes

    key = " ".join(instruction.lower().split())
    for spec in TASKS.values():
        if key == spec.instruction:
            return spec.name
    for spec in TASKS.values():
        if key in spec.paraphrases:
            return spec.name
    return instruction


@dataclass
class _Frames:
    """The frames of one data file, sorted by (episode_index, frame_index), to find an episode's rows."""

    file: str
    states: np.ndarray  # [N, S]
    actions: np.ndarray  # [N, A]
    successes: np.ndarray  # [N] bool (False where the file has no next.success)
    episode: np.ndarray  # [N]
    frame: np.ndarray  # [N]
    index: np.ndarray | None  # [N] the global frame index, where the file has it
    task_index: np.ndarray | None  # [N]
    order: np.ndarray = field(init=False)  # [N] row numbers sorted by (episode_index, frame_index)
    sorted_episodes: np.ndarray = field(init=False)  # [N] episode_index in that order

    def __post_init__(self) -> None:
        self.order = np.lexsort((self.frame, self.episode))
        self.sorted_episodes = self.episode[self.order]

    def rows(self, episode_index: int) -> np.ndarray:
        """Row numbers of the episode's frames, by frame_index."""
        lo, hi = np.searchsorted(self.sorted_episodes, [episode_index, episode_index + 1])
        return self.order[lo:hi]


def _read_frames(root: Path, rel: str, state_dim: int, action_dim: int) -> _Frames:
    table = _read_table(root, rel, _DATA_COLUMNS, "the data file that the episodes file points to (info.json's data_path)")
    file = str(root / rel)
    optional = lambda name, dtype: (  # noqa: E731
        _vectors(table, name, 1, file, dtype)[:, 0] if name in table.column_names else None)
    successes = optional("next.success", bool)
    return _Frames(file=file, states=_vectors(table, "observation.state", state_dim, file),
                   actions=_vectors(table, "action", action_dim, file),
                   successes=np.zeros(table.num_rows, bool) if successes is None else successes,
                   episode=_vectors(table, "episode_index", 1, file, np.int64)[:, 0],
                   frame=_vectors(table, "frame_index", 1, file, np.int64)[:, 0],
                   index=optional("index", np.int64), task_index=optional("task_index", np.int64))


def read_episodes(path: str | Path) -> list[Episode]:
    """Read a dataset folder, validating its schema, shapes and frame ranges.

    A dataset written by LeRobot has none of midas's fields; each has a default: ``midas/task`` the Meta-World task
    whose instruction the episode's task string is (else that string), ``next.success`` False, ``midas/seed``
    UNKNOWN_SEED (-1), ``midas/source`` "unknown", ``midas/reset`` {}, ``midas/config`` empty, and
    ``midas/final_state`` the episode's last state repeated (the last transition then stays in place)."""
    root = Path(path)
    info = read_info(root)
    state_dim = info["features"]["observation.state"]["shape"][0]
    action_dim = info["features"]["action"]["shape"][0]
    data_path = info.get("data_path", DATA_PATH)
    rows = _episode_rows(root)
    instructions = _read_tasks(root)
    frames: dict[str, _Frames] = {}
    episodes, total_frames = [], 0
    for i, (meta_file, row) in enumerate(rows):
        if not all(isinstance(row[k], int) for k in ("dataset_from_index", "dataset_to_index", "length", "episode_index")):
            raise MidasError(f"{meta_file}: episode row {i} has missing frame indices: expected integers.")
        number, lo, hi, length = row["episode_index"], row["dataset_from_index"], row["dataset_to_index"], row["length"]
        if number != i:
            raise MidasError(f"{meta_file}: episode row {i} has episode_index {number}: expected {i} (episodes numbered"
                             " 0, 1, ... in the order of the episodes files).")
        chunk, file_index = row.get("data/chunk_index", 0), row.get("data/file_index", 0)
        if not (isinstance(chunk, int) and isinstance(file_index, int)):
            raise MidasError(f"{meta_file}: episode {number} has data/chunk_index {chunk!r} and data/file_index"
                             f" {file_index!r}: expected the integers that name its data file through data_path.")
        rel = data_path.format(chunk_index=chunk, file_index=file_index)
        if rel not in frames:
            frames[rel] = _read_frames(root, rel, state_dim, action_dim)
        data = frames[rel]
        at = data.rows(number)
        if (length < 1 or hi - lo != length or len(at) != length or np.any(data.frame[at] != np.arange(length))
                or (data.index is not None and np.any(data.index[at] != np.arange(lo, hi)))):
            raise MidasError(f"{meta_file}: episode {number} has frame range [{lo}, {hi}) and length {length}: expected a"
                             f" range of that length whose frames in {data.file} carry its episode_index, frame_index"
                             " 0, 1, ... and index from dataset_from_index on.")
        total_frames += length
        tasks = row["tasks"]
        if not (isinstance(tasks, list) and len(tasks) == 1 and isinstance(tasks[0], str)):
            raise MidasError(f"{meta_file}: episode {number} has tasks {tasks!r}: expected one instruction string.")
        instruction = tasks[0]
        if data.task_index is not None:
            for index in np.unique(data.task_index[at]).tolist():
                if instructions.get(index) != instruction:
                    raise MidasError(f"{data.file}: frames of episode {number} have task_index {index}"
                                     f" ({instructions.get(index)!r} in {TASKS_FILE}): expected the episode's task"
                                     f" {instruction!r}.")
        try:
            reset = {} if row.get("midas/reset") is None else json.loads(row["midas/reset"])
            if not isinstance(reset, dict):
                raise TypeError
        except (json.JSONDecodeError, TypeError):
            raise MidasError(f"{meta_file}: episode {number} has a malformed midas/reset: expected a JSON object.") from None
        final_state = row.get("midas/final_state")
        if final_state is None:
            final_state = data.states[at[-1]]
        elif not isinstance(final_state, list) or len(final_state) != state_dim:
            raise MidasError(f"{meta_file}: column 'midas/final_state' does not hold vectors of length {state_dim}:"
                             f" expected shape [N, {state_dim}].")
        try:
            episode = Episode(
                task=row["midas/task"] if row.get("midas/task") is not None else _task_name(instruction),
                instruction=instruction,
                states=np.concatenate([data.states[at], np.asarray(final_state, np.float32)[None]]),
                actions=data.actions[at],
                successes=data.successes[at],
                reset=reset,
                config=np.asarray(row.get("midas/config") or [], dtype=np.float64),
                seed=UNKNOWN_SEED if row.get("midas/seed") is None else int(row["midas/seed"]),
                source=row.get("midas/source") or "unknown",
            )
        except (MidasError, TypeError, ValueError) as error:
            raise MidasError(f"{data.file}: episode {number}: {str(error).removeprefix('episode: ')}") from None
        episodes.append(episode)
    if info.get("total_episodes") != len(rows) or info.get("total_frames") != total_frames:
        raise MidasError(f"{str(root)!r}: info.json counts {info.get('total_episodes')} episodes and"
                         f" {info.get('total_frames')} frames: expected {len(rows)} and {total_frames} as in the parquet"
                         " files.")
    return episodes
