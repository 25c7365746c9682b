"""agents.stats: the BCa bootstrap intervals of gafd compare."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import bootstrap

from agents.stats import MIN_N, mean_ci


def _percentile_ci(x, seed=0, n=2000):
    """The hand-written percentile interval compare used before (the behaviour BCa replaces)."""
    x = np.asarray(x, float)
    m = x[np.random.default_rng(seed).integers(0, x.size, size=(n, x.size))].mean(axis=1)
    return [float(np.percentile(m, 2.5)), float(np.percentile(m, 97.5))]


def test_a_skewed_sample_gets_scipys_bca_bounds_not_the_percentile_ones():
    x = np.random.default_rng(17).lognormal(0.0, 1.2, size=25)  # ~25 tasks of skewed rewards
    ref = bootstrap((x,), np.mean, n_resamples=100_000, method="BCa", rng=np.random.default_rng(1),
                    vectorized=True).confidence_interval
    tol = 0.1 * (ref.high - ref.low)
    lo, hi = mean_ci(x, seed=0)
    assert lo == pytest.approx(ref.low, abs=tol) and hi == pytest.approx(ref.high, abs=tol)
    # the percentile interval sits lower: its upper bound is off by more than the tolerance
    assert abs(_percentile_ci(x)[1] - ref.high) > tol


def test_all_equal_values_give_a_zero_width_interval_without_warning_or_nan():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for n in (1, 2, 3, 20):
            assert mean_ci(np.full(n, 0.25)) == [0.25, 0.25]


@pytest.mark.parametrize("x", [[], [0.1, 0.4]])
def test_too_few_values_that_differ_claim_no_interval(x):
    assert len(x) < MIN_N
    assert all(math.isnan(v) for v in mean_ci(x))


def test_the_interval_is_seeded():
    x = np.random.default_rng(3).normal(size=12)
    assert mean_ci(x, seed=5) == mean_ci(list(x), seed=5)
    assert mean_ci(x, seed=5) != mean_ci(x, seed=6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3, allow_nan=False), min_size=MIN_N, max_size=30).filter(lambda v: len(set(v)) > 1),
       st.integers(0, 2**31 - 1))
def test_the_interval_is_finite_ordered_and_within_the_data(x, seed):
    lo, hi = mean_ci(x, seed=seed)
    assert math.isfinite(lo) and math.isfinite(hi)
    assert min(x) - 1e-12 <= lo <= hi <= max(x) + 1e-12


@pytest.mark.parametrize("scale", [1e-156, 1.0, 1e150])
def test_the_interval_scales_with_the_data(scale):
    """No under- or overflow at any scale. (Not exact: a resample holding each value once has the
    sample's mean up to rounding, and which side of it rounding puts it on moves BCa's bias
    correction, so the bounds agree to ~0.1%, not to the last digit.)"""
    x = np.random.default_rng(8).lognormal(size=8)
    lo, hi = mean_ci(x, seed=4)
    assert lo < hi
    assert mean_ci(x * scale, seed=4) == pytest.approx([lo * scale, hi * scale], rel=1e-2)
