"""Whole-run statistics in constant memory: per-step values folded into histograms.

A :class:`~profiles.Recorder` keeps every event only for a window of steps; it also folds
every completed step into a :class:`RunAggregates`, whose size does not grow with the
number of steps. Per step it takes, from that step's events:

- the step's duration;
- per task, its work time: the summed duration of its ``cpu``, ``gpu_kernel``, ``copy`` and
  ``map`` spans (and, apart, of its ``dispatch`` spans: the work time of a GPU task
  recorded without device times);
- per lane, its busy time: its ``cpu``, ``dispatch``, ``gpu_kernel``, ``copy`` and ``map``
  spans clipped to the step;
- the fraction of the step during which a CPU task and the device were busy at once;

each into a histogram, and sums over the run: per lane the idle and wait time by cause
and the time covered by any of its spans (clipped to the step). Spans of one lane never
overlap in a recording (a thread does one thing at a time, the OpenCL queue is in
order), so these sums equal the unions that :mod:`profiles.stats` takes of a timeline's
events. Idle spans may reach the recorder steps late (a worker accounts for the end of a
step when it next wakes); they only enter the sums, which do not depend on order. A
:class:`StepSeries` keeps the step times of every step downsampled to at most
:data:`SERIES_BLOCKS` blocks (min, mean, max of each).

Steps are folded in by batches, with numpy: Python touches each event only to split it
into columns, so the cost stays a few microseconds per step. The plain-data form
(:meth:`RunAggregates.to_dict`, a timeline's ``aggregates``) is in ``docs/timelines.md``.

The histograms and the series, with their accuracy (quantiles within 0.5 %), are
:mod:`profiles.histogram`; the kinds of span and the idle causes, :mod:`profiles.kinds`.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from operator import itemgetter
from typing import Any

import numpy as np

from .histogram import (
    LINEAR_BINS,
    LINEAR_STEPS,
    LOG_BINS,
    LOG_LO_NS,
    LOG_RATIO,
    SERIES_BLOCKS,
    Histogram,
    HistogramSet,
    StepSeries,
)
from .kinds import (
    BUSY_KINDS,
    DEVICE_KINDS,
    STEP_START_CAUSE,
    WAKE_UP_CAUSE,
    WORK_KINDS,
    span_idle_cause,
    wake_up_ns,
)

__all__ = [
    "LINEAR_BINS",
    "LINEAR_STEPS",
    "LOG_BINS",
    "LOG_LO_NS",
    "LOG_RATIO",
    "SERIES_BLOCKS",
    "STEP_START_CAUSE",
    "Histogram",
    "HistogramSet",
    "RunAggregates",
    "StepSeries",
    "idle_cause",
]


#: Step bounds kept for clipping spans that arrive after their step was folded in.
RECENT_BOUNDS = 256

FORMAT = "hetsim-aggregates"
VERSION = 1


# -- folding steps in ------------------------------------------------------------------------
class _Codes(dict):
    def __missing__(self, kind):
        return _OTHER


_CODES = _Codes(gpu_kernel=0, dispatch=1, cpu=2, copy=3, map=4, wait=5, idle=6)
_OTHER = 7
_WORK = np.array([c in {_CODES[k] for k in WORK_KINDS} for c in range(8)])
_BUSY = np.array([c in {_CODES[k] for k in BUSY_KINDS} for c in range(8)])
_DEVICE = np.array([c in {_CODES[k] for k in DEVICE_KINDS} for c in range(8)])
_DISPATCH, _CPU, _WAIT, _IDLE = 1, 2, 5, 6
_COLUMNS = [itemgetter(i) for i in range(7)]
_IDLE_KEY = itemgetter(1, 3, 2, 6)  # lane, kind, task, detail


#: What an ``idle`` or ``wait`` span waited for, from its kind, task and detail.
idle_cause = span_idle_cause


class RunAggregates:
    """Statistics of every completed step of a run, in memory that does not grow with the
    number of steps (see the module docstring).

    Args:
        lanes: the lane names (events name lanes by index).
        queue_lane: the index of the OpenCL queue's lane, or None.

    Attributes:
        steps: completed steps folded in; ``first_step``, ``last_step`` their range.
        step_ns: histogram of the step durations; ``step_total_ns`` their sum.
        tasks_seen: task names by row of the task histograms.
        work, dispatch: per task row, histograms of its work and of its dispatch time per
            step it had such spans in (:class:`HistogramSet`).
        work_order, dispatch_order: task rows in order of their first such span.
        busy: per lane, a histogram of its busy ns per step; ``busy_ns`` their sums.
        idle_ns: per lane, ``{cause: ns}`` of idle and wait spans.
        covered_ns: per lane, the ns covered by any of its spans, clipped to the step.
        overlap: histogram of the CPU/GPU overlap fraction per step.
        series: the downsampled step times (:class:`StepSeries`).
        late_work: spans of busy kinds that arrived after their step was folded in (in
            the sums only; the executors here report none).
    """

    def __init__(self, lanes: Sequence[str], queue_lane: int | None = None):
        self.lanes = list(lanes)
        self.queue_lane = queue_lane
        self.steps = 0
        self.first_step: int | None = None
        self.last_step: int | None = None
        self.step_ns = Histogram("log")
        self.step_total_ns = 0
        self.tasks_seen: list[str] = []
        self._row: dict[str, int] = {}
        self.work = HistogramSet()
        self.dispatch = HistogramSet()
        self.work_order: list[int] = []
        self.dispatch_order: list[int] = []
        n = len(self.lanes)
        self._work_seen = np.zeros((0, n), bool)  # task row x lane: had work there
        self._dispatch_seen = np.zeros((0, n), bool)
        self.busy = HistogramSet(n)
        self.busy_ns = [0] * n
        self.idle_ns: list[dict[str, int]] = [{} for _ in range(n)]
        self.covered_ns = [0] * n
        self.overlap = Histogram("linear")
        self.series = StepSeries()
        self.late_work = 0
        self._bounds: OrderedDict[int, tuple[int, int]] = OrderedDict()
        self._idle_groups: dict[tuple, tuple[int, int, str]] = {}

    def fold(
        self,
        bounds: Sequence[tuple[int, int, int]],
        events: Sequence[tuple],
        late: Sequence[tuple] = (),
        sign: int = 1,
    ) -> None:
        """Fold completed steps in (``sign`` 1) or take them back out (-1).

        Args:
            bounds: ``(step, start_ns, end_ns)`` of each step.
            events: ``(step, lane, task, kind, start_ns, end_ns, detail)`` tuples of those
                steps (kinds as strings or ``SpanKind``); events of other steps are
                ignored. To take steps out, give every event they have.
            late: events of steps folded in before (idle time reported late): they enter
                the sums only (idle time by cause, covered time).
        """
        if bounds:
            self._fold_steps(sorted(bounds), events, sign > 0)
        for step, lane, task, kind, s, e, detail in late:
            cause = idle_cause(kind, task, detail)
            if cause is not None:  # unclipped, as profiles.stats.idle_by_cause
                self.idle_ns[lane][cause] = self.idle_ns[lane].get(cause, 0) + sign * (e - s)
            edge = self._bounds.get(step)
            if edge is not None:
                s, e = max(s, edge[0]), min(e, edge[1])
            self.covered_ns[lane] += sign * max(e - s, 0)
            self.late_work += sign * bool(_BUSY[_CODES[kind]])

    def _fold_steps(self, bounds, events, add: bool) -> None:
        sign = 1 if add else -1
        n_steps, n_lanes = len(bounds), len(self.lanes)
        numbers = np.array([b[0] for b in bounds], np.int64)
        starts = np.array([b[1] for b in bounds], np.int64)
        ends = np.array([b[2] for b in bounds], np.int64)
        durations = ends - starts
        (self.step_ns.add if add else self.step_ns.remove)(durations)
        self.step_total_ns += sign * int(durations.sum())
        self.steps += sign * n_steps
        if add:
            low, high = int(numbers[0]), int(numbers[-1])
            self.first_step = low if self.first_step is None else min(self.first_step, low)
            self.last_step = high if self.last_step is None else max(self.last_step, high)
            for step, start, end in bounds:
                self.series.add(step, end - start)
                self._bounds[step] = (start, end)
            while len(self._bounds) > RECENT_BOUNDS:
                self._bounds.popitem(last=False)
        busy = np.zeros(n_steps * n_lanes, np.int64)
        overlap = np.zeros(n_steps)
        if events:
            n = len(events)
            step_a, lane_a, s_a, e_a = (
                np.fromiter(map(_COLUMNS[i], events), np.int64, count=n) for i in (0, 1, 4, 5)
            )
            code = np.fromiter(map(_CODES.__getitem__, map(_COLUMNS[3], events)), np.int64, n)
            idx = np.minimum(np.searchsorted(numbers, step_a), n_steps - 1)
            mine = numbers[idx] == step_a
            code[~mine] = _OTHER  # events of other steps count nowhere
            lo, hi = np.maximum(s_a, starts[idx]), np.minimum(e_a, ends[idx])
            clipped = np.where(mine, np.maximum(hi - lo, 0), 0)
            covered = np.bincount(lane_a, weights=clipped, minlength=n_lanes)
            for lane in range(n_lanes):
                self.covered_ns[lane] += sign * int(covered[lane])
            on = _BUSY[code]
            busy += np.bincount(
                idx[on] * n_lanes + lane_a[on], weights=clipped[on], minlength=busy.size
            ).astype(np.int64)
            rows = self._task_rows(list(map(_COLUMNS[2], events)))
            dur = e_a - s_a
            self._fold_tasks(_WORK[code], idx, rows, lane_a, s_a, dur, n_steps, add, True)
            self._fold_tasks(code == _DISPATCH, idx, rows, lane_a, s_a, dur, n_steps, add, False)
            overlap = self._overlap(code, lane_a, lo, hi, clipped, idx, starts, durations)
            waiting = np.flatnonzero((code == _WAIT) | (code == _IDLE))
            if waiting.size:
                at = waiting.tolist()
                wake = np.array(wake_up_ns(events, at), np.int64)
                self._fold_idle([events[i] for i in at], dur[waiting] - wake, sign)
                if wake.any():  # the wake-up latency is a cause of its own
                    late = np.bincount(lane_a[waiting], weights=wake, minlength=n_lanes)
                    for lane in np.flatnonzero(late).tolist():
                        table = self.idle_ns[lane]
                        table[WAKE_UP_CAUSE] = table.get(WAKE_UP_CAUSE, 0) + sign * int(late[lane])
        (self.overlap.add if add else self.overlap.remove)(overlap)
        per_lane = np.tile(np.arange(n_lanes), n_steps)
        (self.busy.add if add else self.busy.remove)(per_lane, busy)
        sums = busy.reshape(n_steps, n_lanes).sum(axis=0)
        for lane in range(n_lanes):
            self.busy_ns[lane] += sign * int(sums[lane])

    def _fold_idle(self, events: list[tuple], dur: np.ndarray, sign: int) -> None:
        """Idle and wait time by lane and cause: events grouped by (lane, kind, task,
        detail), of which a run has few, and summed per group with numpy."""
        keys = list(map(_IDLE_KEY, events))
        group = self._idle_groups
        for key in set(keys).difference(group):
            lane, kind, task, detail = key
            cause = idle_cause(kind, task, detail)
            assert cause is not None  # the events are idle and wait spans
            group[key] = (len(group), lane, cause)
        ids = np.fromiter((group[k][0] for k in keys), np.int64, count=len(keys))
        sums = np.bincount(ids, weights=dur, minlength=len(group))
        for key in set(keys):
            i, lane, cause = group[key]
            table = self.idle_ns[lane]
            table[cause] = table.get(cause, 0) + sign * int(sums[i])

    def _task_rows(self, names: list[str]) -> np.ndarray:
        """Each event's task as its row in the task histograms (new tasks appended)."""
        row = self._row
        for name in set(names).difference(row):
            row[name] = len(self.tasks_seen)
            self.tasks_seen.append(name)
        need = len(self.tasks_seen)
        if self._work_seen.shape[0] < need:
            grow = max(need, 2 * self._work_seen.shape[0], 8) - self._work_seen.shape[0]
            extra = np.zeros((grow, len(self.lanes)), bool)
            self._work_seen = np.vstack([self._work_seen, extra])
            self._dispatch_seen = np.vstack([self._dispatch_seen, extra])
        return np.fromiter(map(row.__getitem__, names), np.int64, count=len(names))

    def _fold_tasks(self, mask, idx, rows, lane_a, s_a, dur, n_steps, add, work) -> None:
        """Per task, its summed time per step of the events in ``mask``, into its row."""
        if not mask.any():
            return
        hists = self.work if work else self.dispatch
        order = self.work_order if work else self.dispatch_order
        seen = self._work_seen if work else self._dispatch_seen
        n_tasks = len(self.tasks_seen)
        idx, rows, lane_a, s_a, dur = idx[mask], rows[mask], lane_a[mask], s_a[mask], dur[mask]
        key = idx * n_tasks + rows
        size = n_steps * n_tasks
        sums = np.bincount(key, weights=dur, minlength=size).astype(np.int64)
        present = np.flatnonzero(np.bincount(key, minlength=size))
        task_rows = present % n_tasks
        known = np.any(seen, axis=1)  # numpy's stub types the method's result a scalar too
        if add:
            new = ~known[rows]
            if new.any():  # in order of the task's first span (start, lane)
                first = rows[new][np.lexsort((lane_a[new], s_a[new]))].tolist()
                order.extend(dict.fromkeys(first))
            seen[rows, lane_a] = True
            hists.add(task_rows, sums[present])
        else:
            unknown = sorted({self.tasks_seen[t] for t in task_rows[~known[task_rows]].tolist()})
            if unknown:
                raise ValueError(f"tasks {unknown} were never folded in: they cannot be taken out")
            hists.remove(task_rows, sums[present])

    def _overlap(self, code, lane_a, lo, hi, clipped, idx, starts, durations) -> np.ndarray:
        """Per step, the fraction with a CPU span and a device span (queue lane) at once:
        a sweep over the start and end points of both kinds' clipped spans, step by step
        (each step's counts return to zero at its last point)."""
        out = np.zeros(durations.size)
        if self.queue_lane is None:
            return out
        cpu = (code == _CPU) & (clipped > 0)
        device = (lane_a == self.queue_lane) & _DEVICE[code] & (clipped > 0)
        if not cpu.any() or not device.any():
            return out
        sel = cpu | device
        steps = np.concatenate([idx[sel], idx[sel]])
        times = np.concatenate([lo[sel], hi[sel]]) - starts[steps]  # 0 .. the step's length
        order = np.argsort(steps * (int(durations.max()) + 1) + times, kind="stable")
        times, steps = times[order], steps[order]
        c, d = cpu[sel].astype(np.int64), device[sel].astype(np.int64)
        in_cpu = np.cumsum(np.concatenate([c, -c])[order])
        in_device = np.cumsum(np.concatenate([d, -d])[order])
        active = (in_cpu[:-1] > 0) & (in_device[:-1] > 0) & (steps[1:] == steps[:-1])
        both = np.bincount(
            steps[:-1][active], weights=(times[1:] - times[:-1])[active], minlength=out.size
        )
        positive = durations > 0
        out[positive] = both[positive] / durations[positive]
        return out

    # -- statistics ----------------------------------------------------------------------
    def step_ms(self) -> dict[str, float]:
        """``{"p10", "median", "p90"}`` of the step time in ms."""
        return self.step_ns.percentiles(scale=1e-6)

    def phases_ms(self) -> dict[str, float]:
        """Per task with work spans, the median of its work time per step in ms (as
        ``profiles.stats.step_summary``)."""
        out = {}
        for t in self.work_order:
            hist = self.work.histogram(t)
            if hist.n > 0:
                out[self.tasks_seen[t]] = hist.quantile(50) * 1e-6
        return out

    def task_stats(self) -> dict[str, dict[str, Any]]:
        """As :func:`profiles.stats.task_stats`: per task ``median_ms``, ``p90_ms``,
        ``steps`` and ``lanes``, tasks with work spans first (in order of their first
        one), then those timed by their dispatch (no device times)."""
        out = {}
        timed = [(t, self.work, self._work_seen) for t in self.work_order]
        timed += [(t, self.dispatch, self._dispatch_seen) for t in self.dispatch_order]
        for t, hists, seen in timed:
            name = self.tasks_seen[t]
            hist = hists.histogram(t)
            if name in out or hist.n <= 0:
                continue
            out[name] = {
                "median_ms": hist.quantile(50) * 1e-6,
                "p90_ms": hist.quantile(90) * 1e-6,
                "steps": hist.n,
                "lanes": [self.lanes[i] for i in np.flatnonzero(seen[t]).tolist()],
            }
        return out

    def utilisation(self) -> dict[str, float]:
        """Per lane name, its busy fraction of the summed step time (NaN: no step)."""
        total = self.step_total_ns
        return {
            name: (self.busy_ns[i] / total if total else float("nan"))
            for i, name in enumerate(self.lanes)
        }

    def idle_by_cause(self) -> dict[str, dict[str, float]]:
        """As :func:`profiles.stats.idle_by_cause`: per lane, mean ms per step by cause."""
        out = {}
        for i, name in enumerate(self.lanes):
            ranked = sorted(self.idle_ns[i].items(), key=lambda kv: (-kv[1], kv[0]))
            out[name] = {c: ns * 1e-6 / self.steps for c, ns in ranked} if self.steps else {}
        return out

    def unrecorded_ms(self) -> dict[str, float]:
        """As :func:`profiles.stats.unrecorded_ms`: per lane, the mean ms per step that
        none of its spans covers."""
        return {
            name: (
                (self.step_total_ns - self.covered_ns[i]) * 1e-6 / self.steps
                if self.steps
                else float("nan")
            )
            for i, name in enumerate(self.lanes)
        }

    def overlap_fraction(self) -> float:
        """The median over steps of the CPU/GPU overlap fraction (NaN: no step)."""
        return self.overlap.quantile(50)

    # -- plain data ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``docs/timelines.md``)."""

        def tasks(order, hists, seen):
            return {
                self.tasks_seen[t]: {
                    "lanes": np.flatnonzero(seen[t]).tolist(),
                    **hists.histogram(t).to_dict(),
                }
                for t in order
            }

        return {
            "format": FORMAT,
            "version": VERSION,
            "lanes": list(self.lanes),
            "queue_lane": self.queue_lane,
            "steps": self.steps,
            "first_step": self.first_step,
            "last_step": self.last_step,
            "step_total_ns": self.step_total_ns,
            "step_ns": self.step_ns.to_dict(),
            "overlap": self.overlap.to_dict(),
            "work": tasks(self.work_order, self.work, self._work_seen),
            "dispatch": tasks(self.dispatch_order, self.dispatch, self._dispatch_seen),
            "lane_stats": [
                {
                    "busy": self.busy.histogram(i).to_dict(),
                    "busy_ns": self.busy_ns[i],
                    "covered_ns": self.covered_ns[i],
                    "idle_ns": dict(self.idle_ns[i]),
                }
                for i in range(len(self.lanes))
            ],
            "series": self.series.to_dict(),
            "late_work": self.late_work,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunAggregates:
        """Read :meth:`to_dict`'s form; ValueError names a wrong format or version."""
        if data.get("format") != FORMAT or data.get("version") != VERSION:
            raise ValueError(
                f"not hetsim aggregates of version {VERSION} "
                f"(format={data.get('format')!r}, version={data.get('version')!r})"
            )
        out = cls(data["lanes"], data["queue_lane"])
        out.steps = data["steps"]
        out.first_step, out.last_step = data["first_step"], data["last_step"]
        out.step_total_ns = data["step_total_ns"]
        out.step_ns = Histogram.from_dict(data["step_ns"])
        out.overlap = Histogram.from_dict(data["overlap"], "linear")
        for key, hists, order in (
            ("work", out.work, out.work_order),
            ("dispatch", out.dispatch, out.dispatch_order),
        ):
            for name, entry in data[key].items():
                row = out._task_rows([name])[0].item()
                hists.set_row(row, Histogram.from_dict(entry))
                order.append(row)
                seen = out._work_seen if key == "work" else out._dispatch_seen
                seen[row, entry["lanes"]] = True
        for i, lane in enumerate(data["lane_stats"]):
            out.busy.set_row(i, Histogram.from_dict(lane["busy"]))
            out.busy_ns[i] = lane["busy_ns"]
            out.covered_ns[i] = lane["covered_ns"]
            out.idle_ns[i] = dict(lane["idle_ns"])
        out.series = StepSeries.from_dict(data["series"])
        out.late_work = data.get("late_work", 0)
        return out
