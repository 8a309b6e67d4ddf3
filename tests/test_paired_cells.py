"""benchmarks/paired_cells.py: one method's per-cell bench outputs paired against a reference table, with the
average row and the collapse count of issue 16's measure."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "paired_cells.py"


def run(task: str, seed: int, method: str, success: float, curve: list[float] | None = None) -> dict:
    record = {"task": task, "seed": seed, "method": method, "success_rate": success}
    if curve is not None:
        record["curve"] = [{"env_steps": 500 * i, "success_rate": point} for i, point in enumerate(curve)]
    return record


def test_average_row_and_collapse_count(tmp_path):
    cells = tmp_path / "cells"
    for name, records in {
        # BC 0.60: 0.40 right after the warmup is 20 points below (collapse), the online points are not
        "a-s0": [run("a", 0, "midas", 0.90, [0.40, 0.70, 0.90])],
        # BC 0.50: an online point 30 below
        "a-s1": [run("a", 1, "midas", 0.70, [0.50, 0.20, 0.70])],
        # BC 0.30: never more than 15 below (exactly 15 is not a collapse)
        "b-s0": [run("b", 0, "midas", 0.50, [0.15, 0.30, 0.50])],
    }.items():
        (cells / name).mkdir(parents=True)
        (cells / name / "results.json").write_text(json.dumps({"runs": records}))
    reference = tmp_path / "reference.json"
    reference.write_text(json.dumps({"runs": [
        run("a", 0, "bc", 0.60), run("a", 1, "bc", 0.50), run("b", 0, "bc", 0.30),
        run("a", 0, "dice-rl", 0.80), run("a", 1, "dice-rl", 0.60),  # b s0 missing: no average for dice-rl
        run("a", 0, "dsrl", 0.6, [0.6]), run("a", 1, "dsrl", 0.3, [0.3]), run("b", 0, "dsrl", 0.3, [0.3]),
    ]}))
    out = tmp_path / "table.md"
    subprocess.run([sys.executable, str(SCRIPT), str(cells), "--reference", str(reference), "--label", "new",
                    "--out", str(out)], check=True, capture_output=True, text=True)
    text = out.read_text()
    assert "| a s0 | 60 | 80 | 60 | **90** | [40, 70, 90] (collapse right after the warmup only) |" in text
    assert "| a s1 | 50 | 60 | 30 | **70** | [50, 20, 70] (collapse) |" in text
    assert "| b s0 | 30 | - | 30 | **50** | [15, 30, 50] |" in text
    assert "| **average over the 3 cells** | 46.7 | - | 40.0 | **70.0** | |" in text
    # bc has no curves, dice-rl lacks b s0; dsrl's a s1 curve (30 against BC 50) is the one dip
    assert "| cells whose curve dips > 15 points below BC | - | - | 1 | **2** | |" in text
    assert "2 of 3 cells counting the evaluation right after the warmup (a s0, a s1); 1 of 3 counting only the " \
           "online ones (a s1)." in text
    assert "| bc | 3 | +23.3 |" in text


def test_also_adds_another_cells_folder_as_a_reference_column(tmp_path):
    cells, other = tmp_path / "cells", tmp_path / "other"
    for folder, method, success in [(cells, "midas", 0.9), (other, "dice-rl-held-noise", 0.7)]:
        (folder / "a-s0").mkdir(parents=True)
        (folder / "a-s0" / "results.json").write_text(json.dumps({"runs": [
            run("a", 0, "bc", 0.5), run("a", 0, method, success, [0.5, success])]}))
    reference = tmp_path / "reference.json"
    reference.write_text(json.dumps({"runs": [run("a", 0, "bc", 0.5)]}))
    text = subprocess.run([sys.executable, str(SCRIPT), str(cells), "--reference", str(reference), "--label", "new",
                           "--also", str(other), "dice-rl-held-noise", "held"],
                          check=True, capture_output=True, text=True).stdout
    assert "| cell | bc | held | new |" in text
    assert "| a s0 | 50 | 70 | **90** |" in text
    assert "| held | 1 | +20.0 |" in text


def test_several_cells_folders_make_one_column(tmp_path):
    for folder, cell, success in (("first", "a-s0", 0.9), ("second", "a-s1", 0.5)):
        (tmp_path / folder / cell).mkdir(parents=True)
        task, seed = cell.split("-s")
        records = {"runs": [run(task, int(seed), "midas", success)]}
        (tmp_path / folder / cell / "results.json").write_text(json.dumps(records))
    reference = tmp_path / "reference.json"
    reference.write_text(json.dumps({"runs": [run("a", 0, "bc", 0.6), run("a", 1, "bc", 0.4)]}))
    done = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "first"), str(tmp_path / "second"),
                           "--reference", str(reference), "--label", "new"], check=True, capture_output=True, text=True)
    assert "| **average over the 2 cells** | 50.0 | **70.0** | |" in done.stdout
    assert "| bc | 2 | +20.0 |" in done.stdout


def test_plot_draws_a_panel_per_cell_and_refuses_an_unknown_reference_method(tmp_path):
    cells = tmp_path / "cells"
    for cell in ("a-s0", "b-s1"):
        task, seed = cell.split("-s")
        (cells / cell).mkdir(parents=True)
        (cells / cell / "results.json").write_text(json.dumps({"runs": [
            run(task, int(seed), "midas", 0.8, [0.2, 0.5, 0.8])]}))
    reference = tmp_path / "reference.json"
    reference.write_text(json.dumps({"runs": [run("a", 0, "bc", 0.4), run("b", 1, "bc", 0.1),
                                              run("a", 0, "dice-rl", 0.6, [0.3, 0.6])]}))
    plot = tmp_path / "plots" / "curves.png"
    subprocess.run([sys.executable, str(SCRIPT), str(cells), "--reference", str(reference), "--plot", str(plot),
                    "--plot-reference", "dice-rl=DICE-RL, 3,000"], check=True, capture_output=True, text=True)
    import matplotlib.image

    height, width = matplotlib.image.imread(plot).shape[:2]
    assert width > height  # two panels side by side
    assert not list(plot.parent.glob(".*.tmp.png"))
    bad = subprocess.run([sys.executable, str(SCRIPT), str(cells), "--reference", str(reference), "--plot", str(plot),
                          "--plot-reference", "dsrl"], capture_output=True, text=True)
    assert bad.returncode != 0 and "--plot-reference 'dsrl' is not a method of" in bad.stderr
