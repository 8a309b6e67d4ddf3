"""Seeded corruption of the loaders' inputs: every failure is one MidasError sentence, never another exception.

Each loader gets ``CASES`` corrupted inputs (``MIDAS_FUZZ_CASES`` raises it): one file of a small fixture, chosen at
random, has bytes flipped, zeroed or appended, is cut short, removed or swapped for another file of the fixture, or (a
JSON file) has one value replaced by one of another type. A case passes when the loader either loads or raises a
MidasError whose message is one line. The loaders: ``read_episodes`` (a one-episode dataset), a Stage II checkpoint
(``Stage2Run._load``: sealed; unsealed, as written before the seal; and sealed anew after each corruption) and
``load_policy`` on the three policy types.
"""

import json
import os
import shutil
import traceback
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from midas.errors import MidasError

CASES = int(os.environ.get("MIDAS_FUZZ_CASES", "1000"))
JSON_VALUES = [None, -1, 0, 1.5, 10**30, "x", "", [], [1], {}, {"a": 1}, True]


def _leaves(value, path=()):
    """Every (path, value) of a JSON document, containers included."""
    yield path, value
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _leaves(item, (*path, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _leaves(item, (*path, index))


def _retyped(data: bytes, rng) -> bytes:
    document = json.loads(data)
    paths = [p for p, _ in _leaves(document) if p]
    if not paths:
        return json.dumps(JSON_VALUES[rng.integers(len(JSON_VALUES))]).encode()
    *parent, last = paths[rng.integers(len(paths))]
    target = document
    for key in parent:
        target = target[key]
    if isinstance(target, dict) and rng.random() < 0.3:
        del target[last]  # a key left out
    else:
        target[last] = JSON_VALUES[rng.integers(len(JSON_VALUES))]
    return json.dumps(document).encode()


def corrupt(data: bytes, others: list[bytes], is_json: bool, rng) -> tuple[str, bytes | None]:
    """One corruption of a file's bytes: (its kind, the new bytes, or None to remove the file)."""
    kind = rng.choice(["flip", "truncate", "zero", "append", "remove", "swap", "retype"],
                      p=[0.35, 0.2, 0.1, 0.05, 0.05, 0.05, 0.2])
    if kind == "retype" and not is_json:
        kind = "flip"
    out = bytearray(data)
    if kind == "flip" and out:
        for at in rng.integers(0, len(out), size=rng.integers(1, 5)):
            out[at] ^= int(rng.integers(1, 256))
    elif kind == "truncate":
        out = out[:rng.integers(0, max(1, len(out)))]
    elif kind == "zero" and out:
        start = int(rng.integers(0, len(out)))
        end = min(len(out), start + int(rng.integers(1, 65)))
        out[start:end] = bytes(end - start)
    elif kind == "append":
        out += rng.integers(0, 256, size=rng.integers(1, 65), dtype=np.uint8).tobytes()
    elif kind == "remove":
        return kind, None
    elif kind == "swap":
        return kind, others[rng.integers(len(others))] if others else b""
    elif kind == "retype":
        return kind, _retyped(data, rng)
    return str(kind), bytes(out)


def fuzz(folder: Path, load, cases: int, seed: int) -> Counter:
    """``cases`` corruptions of the files under ``folder``, each put back after ``load()`` ran on it; fails the test
    with the first escapes if ``load`` raised anything but a one-line MidasError."""
    rng = np.random.default_rng(seed)
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    original = {p: p.read_bytes() for p in files}
    outcomes, escaped = Counter(), []
    for case in range(cases):
        file = files[rng.integers(len(files))]
        kind, data = corrupt(original[file], [original[p] for p in files if p != file], file.suffix == ".json", rng)
        if data is None:
            file.unlink()
        else:
            file.write_bytes(data)
        try:
            load()
            outcomes["loaded"] += 1
        except MidasError as error:
            outcomes["refused"] += 1
            if "\n" in str(error):
                escaped.append((case, kind, file.relative_to(folder), "MidasError of several lines", str(error)))
        except Exception as error:  # noqa: BLE001 - what the test is about
            frames = [f for f in traceback.extract_tb(error.__traceback__) if "/midas/" in f.filename]
            where = f"{Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else "?"
            escaped.append((case, kind, file.relative_to(folder), type(error).__name__, str(error)[:300], where))
        finally:
            file.write_bytes(original[file])
    outcomes["cases"] = cases
    print(f"{folder.name}: {dict(outcomes)}")
    distinct = {}
    for case in escaped:  # one example of each kind of escape: the exception type and the start of its message
        distinct.setdefault((case[3], case[4][:40]), case)
    assert not escaped, f"{len(escaped)} of {cases} escaped, e.g. " + "; ".join(map(str, list(distinct.values())[:10]))
    return outcomes


def test_read_episodes_refuses_every_corrupted_dataset_in_one_sentence(door_unlock_demos, tmp_path):
    from midas.data.episodes import read_episodes

    folder = tmp_path / "dataset"
    shutil.copytree(door_unlock_demos, folder)
    fuzz(folder, lambda: read_episodes(folder), CASES, seed=1)


@pytest.fixture(scope="module")
def stage2_run(tiny_base, door_unlock_demo, tmp_path_factory):
    """A tiny Stage2Run after a few updates (optimiser states hold tensors), its state saved, and its policy/."""
    from tests.test_stage2 import make_run

    run = make_run(tiny_base, door_unlock_demo, tmp_path_factory.mktemp("fuzz") / "run")
    for _ in range(2):
        run.agent.critic_update(run._batch())
        run.agent.actor_update(run._batch())
        run.agent.warmup_actor_update(run._batch("success"))
    run._save()
    run.save_policy()
    return run


def _without_seal(meta: dict) -> dict:
    return {k: v for k, v in meta.items() if k not in ("files", "checksum")}


def _reseal(state: Path) -> None:
    """Seal a state folder anew over whatever it holds now (a state.json that is no JSON object is left as it is)."""
    from midas.checkpoint import seal

    try:
        meta = json.loads((state / "state.json").read_bytes())
    except (OSError, ValueError):
        return
    if isinstance(meta, dict):
        (state / "state.json").write_text(json.dumps(seal(state, _without_seal(meta))))


@pytest.mark.parametrize("seal", ["sealed", "unsealed", "resealed"])
def test_a_corrupted_stage2_checkpoint_is_refused_in_one_sentence(seal, stage2_run, tmp_path):
    """sealed: as midas writes them; unsealed: as written before the seal, refused whole (damage to it cannot be
    seen); resealed: each corruption sealed anew before the load, so that the loader's own checks behind the seal
    (tensors, optimiser states, counters, replay) meet it, as they would a state written by a faulty midas."""
    run, state = stage2_run, stage2_run.run_dir / "state"
    if seal == "unsealed":
        meta = json.loads((state / "state.json").read_text())
        (state / "state.json").write_text(json.dumps(_without_seal(meta)))
    load = run._load if seal != "resealed" else lambda: (_reseal(state), run._load())
    try:
        if seal == "unsealed":
            with pytest.raises(MidasError, match="has no seal"):  # the fixture itself, intact
                run._load()
        else:
            run._load()
        outcomes = fuzz(state, load, CASES // 2, seed={"sealed": 3, "unsealed": 2, "resealed": 4}[seal])
    finally:
        run._save()
    if seal == "sealed":
        assert outcomes["loaded"] < CASES // 20  # almost every corruption is refused, at the seal
    elif seal == "unsealed":
        assert outcomes["loaded"] == 0  # damaged unsealed states used to load silently (210 of 500)
    run._load()


@pytest.mark.parametrize("kind", ["generalist", "stage1", "stage2"])
def test_a_corrupted_policy_folder_is_refused_in_one_sentence(kind, tiny_base, tiny_stage1, stage2_run, tmp_path):
    from midas.policies.loading import load_policy

    source = {"generalist": tiny_base, "stage1": tiny_stage1 / "policy", "stage2": stage2_run.run_dir / "policy"}[kind]
    folder = tmp_path / "policy"
    shutil.copytree(source, folder)
    if kind == "stage2":  # its base, named relative to the folder
        meta = json.loads((folder / "config.json").read_text())
        meta["base"] = str((source / meta["base"]).resolve())
        (folder / "config.json").write_text(json.dumps(meta))
    load_policy(folder)
    fuzz(folder, lambda: load_policy(folder), -(-CASES // 3), seed=10 + ["generalist", "stage1", "stage2"].index(kind))


# -- what the fuzzing found, each as its own case ---------------------------------------------------------------------
def _not_utf8_strings(table, column):
    """``table`` with the string column ``column`` holding bytes that are not UTF-8 (as a flipped byte leaves it)."""
    import pyarrow as pa

    raw = table.column(column).combine_chunks()
    values = [v.encode() for v in raw.to_pylist()]
    values[0] = b"\xff" + values[0][1:]
    offsets = np.cumsum([0] + [len(v) for v in values]).astype(np.int32)
    broken = pa.Array.from_buffers(pa.string(), len(values), [None, pa.py_buffer(offsets.tobytes()),
                                                              pa.py_buffer(b"".join(values))])
    return table.set_column(table.column_names.index(column), column, broken)


@pytest.mark.parametrize("fault, message", [
    ("instruction not UTF-8", "Cannot read the values in"),
    ("feature not an object", "feature 'action' has shape None: expected [n] with n > 0."),
])
def test_dataset_faults_the_fuzzing_found(fault, message, door_unlock_demos, tmp_path):
    import pyarrow.parquet as pq

    from midas.data.episodes import TASKS_FILE, read_episodes

    folder = tmp_path / "dataset"
    shutil.copytree(door_unlock_demos, folder)
    if fault == "instruction not UTF-8":  # used to escape as a UnicodeDecodeError
        table = pq.read_table(folder / TASKS_FILE)
        pq.write_table(_not_utf8_strings(table, "__index_level_0__"), folder / TASKS_FILE)
    else:  # used to escape as an AttributeError
        info = json.loads((folder / "meta/info.json").read_text())
        info["features"]["action"] = 5
        (folder / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(MidasError) as error:
        read_episodes(folder)
    assert message in str(error.value) and "\n" not in str(error.value), str(error.value)


@pytest.mark.parametrize("fault, message", [
    ("config.json not UTF-8", "expected a UTF-8 JSON file."),
    ("a size out of range", "has config width 1000000: expected a positive integer up to 4096."),
    ("a size of the wrong type", "has config heads 2.5: expected a positive integer up to 4096."),
    ("heads that do not divide the width", "has config heads 3, which do not divide its width 32"),
    ("instructions not a list", "expected a list of the instruction strings"),
])
def test_generalist_faults_the_fuzzing_found(fault, message, tiny_base, tmp_path):
    """Each used to escape as a UnicodeDecodeError, a TypeError deep in torch, an AssertionError or a TypeError."""
    from midas.policies.loading import load_policy

    folder = tmp_path / "policy"
    shutil.copytree(tiny_base, folder)
    config = folder / "config.json"
    meta = json.loads(config.read_text())
    if fault == "config.json not UTF-8":
        config.write_bytes(config.read_bytes().replace(b'"type"', b'"typ\xe9"'))
    else:
        meta["config"].update({"a size out of range": {"width": 10**6}, "a size of the wrong type": {"heads": 2.5},
                               "heads that do not divide the width": {"heads": 3}}.get(fault, {}))
        if fault == "instructions not a list":
            meta["instructions"] = {"open the door": 1}
        config.write_text(json.dumps(meta))
    with pytest.raises(MidasError) as error:
        load_policy(folder)
    assert message in str(error.value) and "\n" not in str(error.value), str(error.value)
