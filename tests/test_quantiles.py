"""Percentiles and medians by one partition: numpy.percentile and numpy.median, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from depthfix.evaluator.quantiles import median, percentiles


def _same(a: float, b: float) -> bool:
    """Equal bits: the value, its sign (-0.0 is not +0.0) and NaN alike."""
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1.0, a) == math.copysign(1.0, b))


def _samples(rng: np.random.Generator):
    """Arrays of 1 to 5000 values: continuous, heavily tied, signed zeros, with a NaN."""
    for trial in range(300):
        n = int(rng.integers(1, 40)) if trial % 2 else int(rng.integers(1, 5000))
        v = rng.normal(0.0, 1.0, n) * [1e-3, 1.0, 1e4][trial % 3]
        if trial % 4 == 1:
            v = np.round(v, 1)  # ties
        if trial % 9 == 2:
            v = np.where(rng.random(n) < 0.5, -0.0, 0.0)
        if trial % 13 == 3:
            v[rng.integers(0, n)] = np.nan
        yield v


@pytest.mark.parametrize("q", [[1], [5, 95], [50, 95], [0, 100], [12.5, 33.3, 99.9]])
def test_percentiles_are_numpys(rng, q):
    """Oracle: numpy.percentile (its default linear method)."""
    for v in _samples(rng):
        got, want = percentiles(v, q), np.percentile(v, q)
        assert all(_same(float(a), float(b)) for a, b in zip(got, want, strict=True)), (v, q, got, want)


def test_the_median_is_numpys(rng):
    """Oracle: numpy.median; -0.0 comes out +0.0 as numpy's mean of the middle gives it."""
    for v in _samples(rng):
        assert _same(median(v), float(np.median(v))), v
    assert _same(median(np.array([-0.0])), 0.0) and math.isnan(median(np.zeros(0)))


def test_no_values_have_no_percentile():
    with pytest.raises(ValueError, match="no values"):
        percentiles(np.zeros(0), [50])
