"""Paired comparisons of two methods over the (task, seed) cells both ran: differences, a bootstrap interval of their
mean and a sign-flip permutation test. Pure functions of arrays; every random draw comes from a fixed seed, so a table
built twice from the same records says the same."""

from __future__ import annotations

from collections.abc import Hashable

import numpy as np

BOOTSTRAP_RESAMPLES = 10_000
PERMUTATION_RESAMPLES = 10_000
EXACT_MAX_PAIRS = 16  # up to 2**16 sign patterns are enumerated; beyond that they are sampled
STATS_SEED = 0
# Fewer pairs get no interval: below 6 not even differences all of one sign reach p < 0.05 (2 / 2**n), and the
# bootstrap of so few pairs is little more than their range.
MIN_PAIRS_FOR_INTERVAL = 6


def paired_differences(a: dict[Hashable, float], b: dict[Hashable, float]) -> tuple[list[Hashable], np.ndarray]:
    """The cells both ``a`` and ``b`` hold (sorted) and the differences a - b there; cells of one alone are dropped."""
    cells = sorted(a.keys() & b.keys())
    return cells, np.array([a[c] - b[c] for c in cells], dtype=float)


def bootstrap_mean_ci(differences: np.ndarray, level: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES,
                      seed: int = STATS_SEED) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean difference: the pairs resampled with replacement."""
    d = np.asarray(differences, dtype=float)
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(resamples, len(d)))].mean(axis=1)  # [resamples]
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(low), float(high)


def sign_flip_p_value(differences: np.ndarray, resamples: int = PERMUTATION_RESAMPLES,
                      seed: int = STATS_SEED) -> tuple[float, str]:
    """Two-sided paired permutation test of a zero mean difference, and how it was computed.

    Under the null each pair's difference is as likely negative as positive, so the p-value is the share of sign
    patterns whose mean is at least as far from 0 as the observed one: all 2**n patterns when n <= EXACT_MAX_PAIRS,
    otherwise ``resamples`` random ones (counting the observed pattern, so p is never 0).
    """
    d = np.asarray(differences, dtype=float)
    n, observed = len(d), abs(d.mean())
    if n <= EXACT_MAX_PAIRS:
        patterns = (np.arange(2**n)[:, None] >> np.arange(n)) & 1  # [2**n, n], every sign pattern once
        extreme = np.abs((1 - 2 * patterns) @ d / n) >= observed - 1e-9  # the tolerance counts ties as extreme
        return float(extreme.mean()), f"sign-flip permutation, exact ({2**n} patterns)"
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(resamples, n))  # [resamples, n]
    extreme = np.abs(signs @ d / n) >= observed - 1e-9
    return float((extreme.sum() + 1) / (resamples + 1)), f"sign-flip permutation, Monte Carlo ({resamples} patterns)"


def compare(a: dict[Hashable, float], b: dict[Hashable, float], alpha: float = 0.05) -> dict:
    """Paired comparison of a - b over their shared cells: n, mean, 95 % bootstrap interval, sign-flip p-value.

    The test needs two pairs at least, the interval MIN_PAIRS_FOR_INTERVAL; a difference is called significant only
    where the interval excludes 0 and the (exact or sampled) sign-flip p-value is below ``alpha``: the percentile
    bootstrap of 15 pairs runs narrow, the permutation test does not.
    """
    cells, d = paired_differences(a, b)
    result = {"n": len(d), "cells": cells, "mean_difference": float(d.mean()) if len(d) else None, "ci95": None,
              "p_value": None, "test": None, "significant": False}
    if len(d) >= 2:
        result["p_value"], result["test"] = sign_flip_p_value(d)
    if len(d) >= MIN_PAIRS_FOR_INTERVAL:
        low, high = bootstrap_mean_ci(d)
        result["ci95"] = [low, high]
        result["significant"] = (low > 0 or high < 0) and result["p_value"] < alpha
    return result
