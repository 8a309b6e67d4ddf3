"""benchmarks/stage1_fit.py's per-phase split: each demonstration's windows in equal time parts, averaged per demo."""

import torch

from tests.fixtures import load_benchmark


def test_phase_errors_average_within_each_demo_then_over_demos():
    fit = load_benchmark("stage1_fit")
    # demo 0: 4 windows, error 1 in its first half and 3 in its second; demo 1: 2 windows, error 5 then 7
    error = torch.tensor([1.0, 1.0, 3.0, 3.0, 5.0, 7.0])[:, None, None].expand(6, 2, 3)
    phases = fit.phase_errors(error, [4, 2], 2)
    assert [p["all"] for p in phases] == [3.0, 5.0]  # (1 + 5) / 2, (3 + 7) / 2: demos weigh equally
    assert phases[0]["per_dim"] == [3.0, 3.0, 3.0]
