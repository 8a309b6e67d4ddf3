import numpy as np
import pytest

from midas.stats import bootstrap_mean_ci, compare, paired_differences, sign_flip_p_value


def test_a_consistent_gain_has_an_interval_that_excludes_zero():
    result = compare({i: 60.0 + d for i, d in enumerate([10, 12, 8, 11, 9, 10])}, {i: 60.0 for i in range(6)})
    assert result["n"] == 6 and result["mean_difference"] == pytest.approx(10.0)
    low, high = result["ci95"]
    assert 8 <= low < 10 < high <= 12  # a mean of resampled values stays within their range
    assert result["significant"]


def test_differences_of_both_signs_have_an_interval_that_includes_zero():
    result = compare({i: d for i, d in enumerate([10, -10, 5, -5, 1, -1])}, {i: 0.0 for i in range(6)})
    low, high = result["ci95"]
    assert low < 0 < high and not result["significant"]
    assert result["p_value"] == 1.0  # a zero mean: every sign pattern is at least as far from 0


@pytest.mark.parametrize("differences, expected", [
    ([1, 1, 1], 2 / 8),  # only all + and all - reach |mean| 1, of 2**3 patterns
    ([2, 1, 1], 2 / 8),  # sums +-4 only in 2 of the 8: |2 +- 1 +- 1| = 4 needs both ones to share the sign of 2
    ([3, -1], 4 / 4),  # |3 - 1| = 2 is the smallest |sum| there is
    ([1, 1, 1, 1, 1, 1], 2 / 64),
])
def test_exact_sign_flip_p_value_by_hand(differences, expected):
    p, how = sign_flip_p_value(np.array(differences, dtype=float))
    assert p == pytest.approx(expected) and "exact" in how


def test_many_pairs_sample_the_sign_patterns_and_never_give_zero():
    p, how = sign_flip_p_value(np.ones(20), resamples=1000)
    assert "Monte Carlo" in how and p == pytest.approx(1 / 1001, abs=2 / 1001)  # the exact p is 2 / 2**20
    assert p > 0


def test_pairs_are_only_the_shared_cells():
    a = {("door", 0): 50.0, ("door", 1): 70.0, ("lock", 0): 10.0}
    b = {("door", 0): 40.0, ("lock", 1): 90.0, ("lock", 0): 20.0}
    cells, d = paired_differences(a, b)
    assert cells == [("door", 0), ("lock", 0)]
    np.testing.assert_array_equal(d, [10.0, -10.0])
    result = compare(a, b)
    assert result["n"] == 2 and result["mean_difference"] == 0.0


def test_too_few_pairs_have_no_interval_and_are_never_significant():
    assert compare({0: 1.0}, {1: 0.0}) == {"n": 0, "cells": [], "mean_difference": None, "ci95": None,
                                           "p_value": None, "test": None, "significant": False}
    one = compare({0: 1.0}, {0: 0.0})
    assert one["n"] == 1 and one["mean_difference"] == 1.0 and one["p_value"] is None and one["ci95"] is None
    five = compare({i: 10.0 + i for i in range(5)}, {i: 0.0 for i in range(5)})  # all of one sign: p = 2 / 32
    assert five["p_value"] == pytest.approx(1 / 16) and five["ci95"] is None and not five["significant"]


def test_the_fixed_seed_makes_the_numbers_reproducible():
    rng = np.random.default_rng(5)
    a, b = ({i: float(v) for i, v in enumerate(rng.uniform(0, 100, 30))} for _ in range(2))
    assert compare(a, b) == compare(dict(reversed(a.items())), b)  # and the order the cells come in does not matter
    d = paired_differences(a, b)[1]
    assert bootstrap_mean_ci(d) == bootstrap_mean_ci(d)
    assert bootstrap_mean_ci(d, seed=1) != bootstrap_mean_ci(d)


def test_a_narrow_interval_with_a_large_p_value_is_not_significant():
    # one big gain among small ones of mixed sign: the bootstrap interval can exclude 0 while the exact test does not
    gains = [25.0, 2.0, 2.0, -1.0, 2.0, 1.0, 1.0, -1.0, 2.0, 2.0, 1.0, -2.0]
    result = compare(dict(enumerate(gains)), {i: 0.0 for i in range(len(gains))})
    assert result["ci95"][0] > 0 and result["p_value"] >= 0.05
    assert not result["significant"]
