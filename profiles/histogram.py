"""Histograms of durations and fractions in constant memory, and a downsampled series of
step times: the building blocks of :mod:`profiles.aggregate`.

Accuracy: durations go into logarithmic bins of relative width 1 % from
:data:`LOG_LO_NS` (10 ns) to 1e13 ns, with zero in a bin of its own. A quantile is
np.percentile's linear interpolation between order statistics, each order statistic
taken as its bin's geometric middle, clamped to the exact minimum and maximum: within
0.5 % of the exact value (within 5 ns below 10 ns; exact for 0). Fractions have 1,000
linear bins on (0, 1] and one for 0: within 0.0005, exact for 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

#: Log bins: bin 0 holds 0 (and less), bin 1 (0, LOG_LO_NS), bin i >= 2
#: [lo r^(i-2), lo r^(i-1)) with r = LOG_RATIO.
LOG_LO_NS = 10.0
LOG_RATIO = 1.01
LOG_BINS = 2 + math.ceil(math.log(1e13 / LOG_LO_NS) / math.log(LOG_RATIO))
#: Linear bins of a fraction: bin 0 holds 0 (and less), bin i >= 1 ((i-1)/N, i/N].
LINEAR_STEPS = 1000
LINEAR_BINS = 1 + LINEAR_STEPS
#: Most blocks a :class:`StepSeries` keeps; it doubles its block length when full.
SERIES_BLOCKS = 512
_LOG_SCALE = 1.0 / math.log(LOG_RATIO)
_LOG_MIDDLE = math.sqrt(LOG_RATIO)


def _bins(kind: str, values: np.ndarray) -> np.ndarray:
    """The bin index of each value (clamped to the last bin): the one computation adding
    and removing share, so that a value taken out finds its bin."""
    if kind == "linear":
        index = np.ceil(values.astype(np.float64) * LINEAR_STEPS).astype(np.int64)
        return np.clip(index, 0, LINEAR_STEPS)
    v = np.maximum(values.astype(np.float64), LOG_LO_NS)
    index = 2 + np.floor(np.log(v / LOG_LO_NS) * _LOG_SCALE).astype(np.int64)
    index = np.minimum(index, LOG_BINS - 1)
    return np.where(values <= 0, 0, np.where(values < LOG_LO_NS, 1, index))


def _middle(kind: str, index: int) -> float:
    """The value a bin stands for: 0 for bin 0, else its geometric (log) or arithmetic
    (linear) middle."""
    if index == 0:
        return 0.0
    if kind == "linear":
        return (index - 0.5) / LINEAR_STEPS
    if index == 1:
        return LOG_LO_NS / 2
    return LOG_LO_NS * LOG_RATIO ** (index - 2) * _LOG_MIDDLE


def _n_bins(kind: str) -> int:
    if kind not in ("log", "linear"):
        raise ValueError(f"histogram kind must be 'log' or 'linear', got {kind!r}")
    return LOG_BINS if kind == "log" else LINEAR_BINS


class Histogram:
    """Counts of values in fixed bins, with their exact count, sum, minimum and maximum.

    Args:
        kind: ``"log"`` (durations in integer ns, bins of relative width 1 %) or
            ``"linear"`` (fractions in [0, 1], bins 0.001 wide).
    """

    __slots__ = ("kind", "counts", "n", "total", "lo", "hi")

    def __init__(self, kind: str = "log"):
        self.kind = kind
        self.counts = np.zeros(_n_bins(kind), np.int64)
        self.n = 0
        self.total: int | float = 0 if kind == "log" else 0.0
        self.lo: int | float | None = None
        self.hi: int | float | None = None

    def _values(self, values) -> np.ndarray:
        return np.asarray(values, dtype=np.int64 if self.kind == "log" else np.float64).ravel()

    def add(self, values) -> None:
        """Add a value or an array of values."""
        values = self._values(values)
        if not values.size:
            return
        np.add.at(self.counts, _bins(self.kind, values), 1)
        self.n += int(values.size)
        self.total += values.sum().item()
        lo, hi = values.min().item(), values.max().item()
        self.lo = lo if self.lo is None else min(self.lo, lo)
        self.hi = hi if self.hi is None else max(self.hi, hi)

    def remove(self, values) -> None:
        """Take out values added before (the minimum and maximum stay, as bounds).

        Raises:
            ValueError: a bin holds fewer values than are taken out of it.
        """
        values = self._values(values)
        if not values.size:
            return
        taken = np.bincount(_bins(self.kind, values), minlength=self.counts.size)
        if (taken > self.counts).any():
            raise ValueError("values taken out of a histogram were not all added to it")
        self.counts -= taken
        self.n -= int(values.size)
        self.total -= values.sum().item()

    def quantile(self, q: float) -> float:
        """The ``q``-th percentile (0..100) of the values, as ``np.percentile`` (linear
        interpolation) gives it within the accuracy of the module docstring; NaN when
        empty."""
        if self.n <= 0:
            return float("nan")
        rank = (self.n - 1) * q / 100.0
        below = math.floor(rank)
        cumulative = np.cumsum(self.counts)
        lower = _middle(self.kind, int(np.searchsorted(cumulative, below + 1)))
        upper = _middle(self.kind, int(np.searchsorted(cumulative, min(below + 1, self.n - 1) + 1)))
        value = lower + (upper - lower) * (rank - below)
        if self.lo is not None:
            assert self.hi is not None  # set with lo
            value = min(max(value, self.lo), self.hi)
        return float(value)

    def percentiles(self, qs: Sequence[float] = (10, 50, 90), scale: float = 1.0) -> dict:
        """``{"p10": ..., "median": ..., "p90": ...}`` times ``scale`` (the keys of
        ``profiles.stats.percentiles``)."""
        return {("median" if q == 50 else f"p{q}"): self.quantile(q) * scale for q in qs}

    def to_dict(self) -> dict[str, Any]:
        """``{"n", "sum", "min", "max", "bins": [[index, count], ...]}`` (non-empty bins)."""
        nonzero = np.flatnonzero(self.counts)
        return {
            "n": self.n,
            "sum": self.total,
            "min": self.lo,
            "max": self.hi,
            "bins": [[int(i), int(c)] for i, c in zip(nonzero, self.counts[nonzero], strict=True)],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], kind: str = "log") -> Histogram:
        out = cls(kind)
        for index, count in data["bins"]:
            out.counts[index] = count
        out.n, out.total, out.lo, out.hi = data["n"], data["sum"], data["min"], data["max"]
        return out


class HistogramSet:
    """Log histograms of durations, one per row of one count matrix, so that a batch of
    values for many rows (tasks, lanes) goes in with a few numpy calls. Rows are indices
    the caller chooses; the matrix grows to fit."""

    def __init__(self, rows: int = 0):
        self.counts = np.zeros((0, LOG_BINS), np.int64)
        self.n = np.zeros(0, np.int64)
        self.total = np.zeros(0, np.int64)
        self.lo = np.zeros(0, np.int64)
        self.hi = np.zeros(0, np.int64)
        self.ensure(rows)

    def ensure(self, rows: int) -> None:
        """Make room for rows ``0 .. rows - 1`` (capacity doubles)."""
        have = self.counts.shape[0]
        if rows <= have:
            return
        grow = max(rows, 2 * have, 8) - have
        big = np.iinfo(np.int64).max
        self.counts = np.vstack([self.counts, np.zeros((grow, LOG_BINS), np.int64)])
        self.n = np.concatenate([self.n, np.zeros(grow, np.int64)])
        self.total = np.concatenate([self.total, np.zeros(grow, np.int64)])
        self.lo = np.concatenate([self.lo, np.full(grow, big, np.int64)])
        self.hi = np.concatenate([self.hi, np.full(grow, -big, np.int64)])

    def add(self, rows: np.ndarray, values: np.ndarray) -> None:
        """Add ``values[i]`` (ns) to row ``rows[i]`` for every i."""
        if not rows.size:
            return
        self.ensure(int(rows.max()) + 1)
        size = self.n.size
        np.add.at(self.counts, (rows, _bins("log", values)), 1)
        self.n += np.bincount(rows, minlength=size)
        self.total += np.bincount(rows, weights=values, minlength=size).astype(np.int64)
        np.minimum.at(self.lo, rows, values)
        np.maximum.at(self.hi, rows, values)

    def remove(self, rows: np.ndarray, values: np.ndarray) -> None:
        """Take out values added before; raises ValueError when they were not."""
        if not rows.size:
            return
        size = self.n.size
        if int(rows.max()) >= size:
            raise ValueError("values taken out of a histogram were not all added to it")
        np.subtract.at(self.counts, (rows, _bins("log", values)), 1)
        if (self.counts[np.unique(rows)] < 0).any():
            raise ValueError("values taken out of a histogram were not all added to it")
        self.n -= np.bincount(rows, minlength=size)
        self.total -= np.bincount(rows, weights=values, minlength=size).astype(np.int64)

    def histogram(self, row: int) -> Histogram:
        """Row ``row`` as a :class:`Histogram` (a copy)."""
        out = Histogram("log")
        if row < self.n.size and self.n[row] > 0:
            out.counts[:] = self.counts[row]
            out.n, out.total = int(self.n[row]), int(self.total[row])
            out.lo, out.hi = int(self.lo[row]), int(self.hi[row])
        return out

    def set_row(self, row: int, hist: Histogram) -> None:
        self.ensure(row + 1)
        self.counts[row] = hist.counts
        self.n[row], self.total[row] = hist.n, hist.total
        big = np.iinfo(np.int64).max
        self.lo[row] = big if hist.lo is None else hist.lo
        self.hi[row] = -big if hist.hi is None else hist.hi


class StepSeries:
    """Step times of every step, downsampled: consecutive steps in blocks of ``block``
    steps, at most ``capacity`` blocks; when full, neighbouring blocks merge and
    ``block`` doubles. A row is ``[first_step, steps, min_ns, sum_ns, max_ns]``."""

    COLUMNS = ("first_step", "steps", "min_ns", "sum_ns", "max_ns")

    def __init__(self, capacity: int = SERIES_BLOCKS):
        if capacity < 2 or capacity % 2:
            raise ValueError(f"series capacity must be an even number >= 2, got {capacity}")
        self.capacity = capacity
        self.block = 1
        self.rows: list[list[int]] = []
        self._open: list[int] | None = None

    def add(self, step: int, ns: int) -> None:
        row = self._open
        if row is None:
            row = self._open = [step, 0, ns, 0, ns]
        row[1] += 1
        row[3] += ns
        if ns < row[2]:
            row[2] = ns
        if ns > row[4]:
            row[4] = ns
        if row[1] >= self.block:
            self.rows.append(row)
            self._open = None
            if len(self.rows) >= self.capacity:
                self._halve()

    def _halve(self) -> None:
        merged = []
        for a, b in zip(self.rows[0::2], self.rows[1::2], strict=True):
            merged.append([a[0], a[1] + b[1], min(a[2], b[2]), a[3] + b[3], max(a[4], b[4])])
        self.rows = merged
        self.block *= 2

    def all_rows(self) -> list[list[int]]:
        """Every block, the unfinished last one included."""
        return [list(r) for r in self.rows] + ([list(self._open)] if self._open else [])

    def to_dict(self) -> dict[str, Any]:
        return {"block": self.block, "columns": list(self.COLUMNS), "rows": self.all_rows()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StepSeries:
        out = cls()
        out.block = data["block"]
        rows = [list(r) for r in data["rows"]]
        if rows and rows[-1][1] < out.block:
            out._open = rows.pop()
        out.rows = rows
        return out
