"""Set operations on time intervals: the one implementation :mod:`profiles.stats` and the
benchmark suite's timeline analysis (:mod:`sim_tasks.bench.analysis`) share.

An interval is ``(start, end)`` with ``start < end`` (ns in a timeline; any unit works);
a *merged* list is sorted and disjoint, as :func:`union` returns. Empty intervals
(``end <= start``) are dropped everywhere.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

Interval = tuple[int, int]


def union(intervals: Iterable[Interval]) -> list[Interval]:
    """Sorted disjoint union of ``(start, end)`` intervals (empty ones dropped; touching
    ones joined)."""
    merged: list[list[int]] = []
    for start, end in sorted(intervals):
        if end <= start:
            continue
        if merged and start <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], end)
        else:
            merged.append([start, end])
    return [(s, e) for s, e in merged]


def clip(intervals: Iterable[Interval], lo: int, hi: int) -> list[Interval]:
    """Each interval cut to ``[lo, hi)``; those left empty are dropped (order kept)."""
    return [(max(s, lo), min(e, hi)) for s, e in intervals if min(e, hi) > max(s, lo)]


def length(merged: Iterable[Interval]) -> int:
    """Summed length of the intervals (of a merged list: the time they cover)."""
    return sum(e - s for s, e in merged)


def complement(merged: Sequence[Interval], lo: int, hi: int) -> list[Interval]:
    """``[lo, hi)`` minus a merged interval list, as a merged list."""
    out, cursor = [], lo
    for s, e in merged:
        if s > cursor:
            out.append((cursor, min(s, hi)))
        cursor = max(cursor, e)
    if cursor < hi:
        out.append((cursor, hi))
    return [(s, e) for s, e in out if e > s]


def intersection(a: Sequence[Interval], b: Sequence[Interval]) -> list[Interval]:
    """Intersection of two merged interval lists, as a merged list."""
    i = j = 0
    out = []
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi > lo:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def intersection_length(a: Sequence[Interval], b: Sequence[Interval]) -> int:
    """Time covered by both of two merged interval lists."""
    return length(intersection(a, b))
