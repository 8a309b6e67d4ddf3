"""benchmarks/embedding_probe.py: the cross-validated ridge probe, and a short run on real resets."""

import json

import numpy as np

from tests.fixtures import load_benchmark


def test_ridge_probe_reads_a_linear_value_and_not_noise():
    script = load_benchmark("embedding_probe")
    rng = np.random.default_rng(0)
    features = rng.normal(size=(200, 8))
    linear = features @ rng.normal(size=8) + 0.3
    r2, rmse = script.ridge_cv(features, linear, ridge=1e-6)
    assert r2 > 0.999 and rmse < 1e-2
    r2_noise, _ = script.ridge_cv(features, rng.normal(size=200), ridge=1e-6)
    assert r2_noise < 0.1


def test_probe_on_door_unlock_scenes(tiny_base, tmp_path):
    script = load_benchmark("embedding_probe")
    out = tmp_path / "probe.json"
    assert script.main(["--task", "door-unlock", "--policy", str(tiny_base), "--scenes", "20", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    # door-unlock varies the lock's x and y; its z is fixed and left out
    assert [row["value"] for row in rows] == [0, 1]
    # the raw state holds the lock's position, so the control probe reads it almost exactly
    assert all(row["state_r2"] > 0.95 for row in rows)


def test_too_few_scenes_is_refused(tiny_base, capsys):
    script = load_benchmark("embedding_probe")
    assert script.main(["--task", "door-unlock", "--policy", str(tiny_base), "--scenes", "4"]) == 2
    assert "at least 10" in capsys.readouterr().err
