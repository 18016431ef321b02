"""Robust statistics of measured samples: a cost that one disturbed sample does not move
(:func:`robust_cost`), and the spread of predictions between draws of samples
(:func:`prediction_spread`). The placer's calibration uses them (:mod:`taskgraph.placement`).
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence

#: Samples beyond this many median absolute deviations (scaled to a normal standard
#: deviation) from a task's median are dropped before its cost is taken: a step another
#: process preempted lies far out, while 99.7% of normal noise lies within 3.
OUTLIER_MADS = 3.0
#: The normal distribution's standard deviation over its median absolute deviation.
_MAD_SCALE = 1.4826


def inlier_mask(values: Sequence[float], mads: float = OUTLIER_MADS) -> list[bool]:
    """For each of ``values``, whether it lies within ``mads`` scaled median absolute
    deviations of their median. With no deviation (more than half the values equal) the
    values off the median are the outliers; fewer than 3 values are all kept."""
    if len(values) < 3:
        return [True] * len(values)
    mid = statistics.median(values)
    spread = _MAD_SCALE * statistics.median(abs(v - mid) for v in values)
    return [abs(v - mid) <= mads * spread for v in values]


def inliers(values: Sequence[float], mads: float = OUTLIER_MADS) -> list[float]:
    """``values`` without the outliers of :func:`inlier_mask`, in their order."""
    return [v for v, keep in zip(values, inlier_mask(values, mads), strict=True) if keep]


def robust_cost(values: Sequence[float], mads: float = OUTLIER_MADS) -> float:
    """The median of :func:`inliers` of ``values`` (one task's samples, any unit)."""
    return float(statistics.median(inliers(values, mads)))


def prediction_spread(draws: Sequence[float]) -> float:
    """The spread of a placement's predicted steps under draws of calibration samples (s):
    their interquartile range (0 for fewer than 2 draws)."""
    if len(draws) < 2:
        return 0.0
    q1, _, q3 = statistics.quantiles(draws, n=4, method="inclusive")
    return float(q3 - q1)
