"""Interval set operations (``profiles.intervals``), against a brute-force count of the
covered integer points."""

import random

import pytest

from profiles.intervals import (
    clip,
    complement,
    intersection,
    intersection_length,
    length,
    union,
)


def points(intervals):
    """The integer points ``[s, e)`` the intervals cover (the brute-force reference)."""
    return {t for s, e in intervals for t in range(s, e)}


def random_intervals(rng, n=8, span=60):
    out = []
    for _ in range(n):
        s = rng.randrange(span)
        out.append((s, s + rng.randrange(-3, 15)))  # some empty or reversed
    return out


def is_merged(intervals):
    return all(s < e for s, e in intervals) and all(
        a[1] < b[0] for a, b in zip(intervals, intervals[1:], strict=False)
    )


def test_union_joins_overlapping_and_touching_and_drops_empty():
    assert union([(5, 7), (0, 2), (2, 3), (6, 9), (4, 4), (8, 1)]) == [(0, 3), (5, 9)]
    assert union([]) == []


def test_clip_cuts_to_the_window_and_keeps_order():
    assert clip([(5, 12), (-3, 2), (20, 30), (9, 10)], 0, 10) == [(5, 10), (0, 2), (9, 10)]


def test_complement_of_a_merged_list():
    assert complement([(2, 4), (6, 8)], 0, 10) == [(0, 2), (4, 6), (8, 10)]
    assert complement([(0, 10)], 0, 10) == []
    assert complement([], 3, 5) == [(3, 5)]


def test_intersection_of_two_merged_lists():
    a, b = [(0, 5), (8, 12)], [(3, 9), (11, 20)]
    assert intersection(a, b) == [(3, 5), (8, 9), (11, 12)]
    assert intersection_length(a, b) == 4


@pytest.mark.parametrize("seed", range(20))
def test_operations_agree_with_covered_points(seed):
    rng = random.Random(seed)
    a, b = random_intervals(rng), random_intervals(rng)
    ua, ub = union(a), union(b)
    assert is_merged(ua) and points(ua) == points(a)
    assert length(ua) == len(points(a))
    lo, hi = 10, 50
    window = set(range(lo, hi))
    assert points(clip(a, lo, hi)) == points(a) & window
    comp = complement(ua, lo, hi)
    assert is_merged(comp) and points(comp) == window - points(a)
    both = intersection(ua, ub)
    assert is_merged(both) and points(both) == points(a) & points(b)
    assert intersection_length(ua, ub) == len(points(a) & points(b))
