"""Confidence intervals of the comparisons (``gafd compare``, the model card): one home.

A mean over tasks, or a paired difference of two policies on the same tasks (bootstrap the
per-task differences: pass ``a - b``), gets a bias-corrected and accelerated (BCa) bootstrap
interval from :func:`scipy.stats.bootstrap`. On 20-30 skewed values the plain percentile interval
of the bootstrap means (what GAFD used before) under-covers; BCa corrects for the skew.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np

__all__ = ["MIN_N", "N_RESAMPLES", "mean_ci"]

#: the fewest values an interval is given for (unless they are all equal): below that the
#: bootstrap has too few distinct resamples and BCa's jackknife too few points
MIN_N = 3
#: bootstrap resamples of every interval
N_RESAMPLES = 2000


def mean_ci(x: Sequence[float] | np.ndarray, seed: int = 0, n_resamples: int = N_RESAMPLES,
            level: float = 0.95) -> list[float]:
    """The ``level`` BCa bootstrap interval ``[low, high]`` of the mean of ``x`` (1-D, any unit).

    For a paired comparison pass the per-task differences ``a - b``. The resampling is seeded by
    ``seed`` (the same ``x`` and ``seed`` give the same interval in any process).

    Guards: values that are all equal (one value included) give the zero-width interval
    ``[v, v]`` (there is nothing to resample; scipy's BCa would give NaN and a warning); fewer than
    :data:`MIN_N` values that differ, or none, give ``[nan, nan]`` (no interval can be claimed:
    ``null`` in results.json, ``n/a`` in the tables). Where BCa is undefined (every resample
    mean on one side of the mean) the percentile interval of the same resamples stands in.
    """
    a = np.asarray(x, dtype=float).ravel()
    if a.size and np.all(a == a[0]):
        return [float(a[0]), float(a[0])]
    if a.size < MIN_N:
        return [math.nan, math.nan]
    from scipy.stats import bootstrap

    # the interval of the mean is affine-equivariant: bootstrap the standardised values so that
    # BCa's jackknife neither underflows (values ~1e-150) nor overflows, then map back
    loc, scale = float(np.mean(a)), float(np.ptp(a))  # ptp > 0: not all equal; no squares to under- or overflow
    z = (a - loc) / scale
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a NaN bound is handled below
        ci = bootstrap((z,), np.mean, n_resamples=n_resamples, confidence_level=level, method="BCa",
                       rng=np.random.default_rng(seed), vectorized=True).confidence_interval
    lo, hi = float(ci.low), float(ci.high)
    if not (math.isfinite(lo) and math.isfinite(hi)):  # BCa undefined (no resample mean below the mean)
        ci = bootstrap((z,), np.mean, n_resamples=n_resamples, confidence_level=level, method="percentile",
                       rng=np.random.default_rng(seed), vectorized=True).confidence_interval
        lo, hi = float(ci.low), float(ci.high)
    # every resample's mean lies within the data: keep the rounding of the map back there too
    lo_x, hi_x = float(a.min()), float(a.max())
    return [min(max(loc + scale * lo, lo_x), hi_x), min(max(loc + scale * hi, lo_x), hi_x)]
