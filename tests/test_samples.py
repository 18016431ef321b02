"""Robust statistics of measured samples (taskgraph.samples)."""

import numpy as np
import pytest
from test_placement import CLEAN_US

from taskgraph.samples import inlier_mask, inliers, prediction_spread, robust_cost


def test_an_outlying_sample_does_not_move_the_robust_cost():
    disturbed = [*CLEAN_US[:3], 2500.0, *CLEAN_US[3:]]
    assert inliers(disturbed) == CLEAN_US
    assert robust_cost(disturbed) == robust_cost(CLEAN_US) == pytest.approx(100.25)
    # the plain median moves
    assert float(np.median(disturbed)) != robust_cost(CLEAN_US)
    # a slow sample within the spread is kept; few samples are kept as they are
    assert all(inlier_mask([*CLEAN_US, 104.0]))
    assert inliers([1.0, 50.0]) == [1.0, 50.0]
    # no spread at all: what differs from the majority is the outlier
    assert inliers([5.0, 5.0, 5.0, 9.0]) == [5.0, 5.0, 5.0]


def test_the_prediction_spread_is_the_interquartile_range():
    assert prediction_spread([1.0, 2.0, 3.0, 4.0, 5.0]) == pytest.approx(2.0)
    assert prediction_spread([7.0]) == 0.0 and prediction_spread([]) == 0.0
