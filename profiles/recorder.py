"""The recording observer: one buffer per lane, no lock, a bounded window of full events,
statistics of every step, and optionally every event streamed to a file."""

from __future__ import annotations

import json
from collections import OrderedDict, deque
from operator import itemgetter
from pathlib import Path
from typing import Any, Literal, TextIO, overload

from taskgraph import QUEUE_LANE_NAME
from taskgraph.observer import Observer, RunInfo, SpanKind

from .aggregate import RunAggregates
from .run import RunDescription
from .timeline import Event, Timeline, stream_header

#: Steps kept in full from the recording's first step on: warm-up and the first steps
#: after it (``profiles.stats.step_summary`` needs the warm-up steps to leave them out
#: of the whole-run statistics).
DEFAULT_KEEP_FIRST = 20
#: The most recent steps kept in full.
DEFAULT_KEEP_LAST = 500
#: Completed steps folded into the aggregates at once (numpy works by batches).
BATCH_STEPS = 128

_KIND_VALUE = {k: k.value for k in SpanKind}
_STEP = itemgetter(0)
_JSON_CACHE_LIMIT = 4096


@overload
def _count(name: str, value: Any, allow_none: Literal[False] = False) -> int: ...
@overload
def _count(name: str, value: Any, allow_none: bool) -> int | None: ...
def _count(name: str, value: Any, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        extra = " or None" if allow_none else ""
        raise ValueError(f"Recorder {name} must be a non-negative integer{extra}, got {value!r}")
    return value


class Recorder(Observer):
    """Records a run in memory that does not grow with its length.

    Each lane's thread appends its spans to its own list (the hot path takes no lock);
    the control thread drains the lists at the end of every step (``on_step_end``) and

    - folds completed steps, :data:`BATCH_STEPS` at a time, into the run's statistics
      (:attr:`aggregates`, a :class:`~profiles.aggregate.RunAggregates`: histograms of the
      step time, of each task's work time and each lane's busy time per step, idle time
      by cause, CPU/GPU overlap, a downsampled step-time series; complete after
      :meth:`timeline` or the run's end),
    - keeps the step's events in full when it is one of the first ``keep_first`` steps of
      the recording or one of the last ``keep_last``, dropping the oldest kept step beyond
      that,
    - and with ``stream``, appends every drained event and the step's bounds to that file
      as JSON lines (``Timeline.load`` reads it back) and flushes it.

    Workers may report a step's idle spans after the step ended (when they next wake);
    such a span goes to the sums, the stream, and its step's events if that step is kept.
    Several runs with the same lanes (a resumed run, say) append to one recording.
    :meth:`timeline` is to be called on the thread that runs the executor (between steps
    or after the run).

    Device spans in the timeline are moved by the clock drift measured between the
    calibrations at each run's start and end (``Timeline.clock`` keeps both, the drift and
    the residual uncertainty); the aggregates and the stream hold them uncorrected (the
    drift is a few ppm: it moves times, not durations).

    The facts each run states at its start (``RunInfo.meta``, merged over ``meta``) become
    the timeline's :class:`~profiles.run.RunDescription` (:meth:`description`).

    Args:
        device_times: read OpenCL profiling times for kernel and copy spans.
        meta: facts about the run that its executor does not state (``precision``, say),
            by :class:`~profiles.run.RunDescription` field name; others go to its
            ``extra``.
        keep_first: steps kept in full from the first recorded step on (warm-up included).
        keep_last: the most recent steps kept in full; None keeps every step (memory then
            grows with the run).
        stream: a file to write every event to as it is recorded (JSON lines); it is
            created (or emptied) when the first run starts.
    """

    def __init__(
        self,
        device_times: bool = True,
        meta: dict | None = None,
        keep_first: int = DEFAULT_KEEP_FIRST,
        keep_last: int | None = DEFAULT_KEEP_LAST,
        stream: str | Path | None = None,
    ):
        self.wants_device_times = device_times
        self.meta = dict(meta or {})
        self.keep_first = _count("keep_first", keep_first)
        self.keep_last = _count("keep_last", keep_last, allow_none=True)
        self.stream = Path(stream) if stream is not None else None
        self.lanes: list[str] = []
        self.graph = ""
        self.executor = ""
        self.error: BaseException | None = None
        self.aggregates: RunAggregates | None = None
        self._buffers: list[list[tuple]] = []
        self._open: list[tuple] = []  # events of steps not completed yet
        self._incomplete: deque[tuple] = deque(maxlen=100_000)  # of steps that never did
        self._first: dict[int, tuple[tuple[int, int, int], list[tuple]]] = {}
        self._last: OrderedDict[int, tuple[tuple[int, int, int], list[tuple]]] = OrderedDict()
        self._origin: int | None = None  # the first recorded step
        self._done: int | None = None  # the last completed step
        self._fh: TextIO | None = None
        self._runs = 0
        self._json: dict[str, str] = {}
        # Steps, their events and late events waiting to be folded into the aggregates.
        self._batch: list[tuple[int, int, int]] = []
        self._batch_events: list[tuple] = []
        self._batch_late: list[tuple] = []
        self._clocks: list[tuple[dict, dict]] = []  # per run: start and end calibrations

    # -- observer hooks ------------------------------------------------------------------
    def on_run_start(self, run: RunInfo) -> None:
        if self._buffers and list(run.lanes) != self.lanes:
            raise ValueError(
                f"this recorder holds lanes {self.lanes}; a run with lanes {list(run.lanes)} "
                "needs a recorder of its own"
            )
        if not self._buffers:
            self.lanes = list(run.lanes)
            self._buffers = [[] for _ in run.lanes]
            queue = self.lanes.index(QUEUE_LANE_NAME) if QUEUE_LANE_NAME in self.lanes else None
            self.aggregates = RunAggregates(self.lanes, queue)
        self.graph, self.executor = run.graph, run.executor
        self.meta.update(run.meta)
        self.description()  # a fact of the wrong type is refused before any task runs
        if self.stream is not None:
            self._open_stream(run)
        self._runs += 1

    def on_span(self, lane, step, task, kind, start_ns, end_ns, detail=""):
        self._buffers[lane].append((step, lane, task, kind, start_ns, end_ns, detail))

    def on_step_end(self, step: int, start_ns: int, end_ns: int) -> None:
        drained = self._drain()
        if self._origin is None or step < self._origin:
            self._origin = step
        events = self._take_open(step)
        self._done = step if self._done is None else max(self._done, step)
        bounds = (step, start_ns, end_ns)
        self._batch.append(bounds)
        self._batch_events += events
        if len(self._batch) >= BATCH_STEPS:
            self._fold()
        if step - self._origin < self.keep_first:
            self._first[step] = (bounds, events)
        elif self.keep_last is None or self.keep_last > 0:
            self._last[step] = (bounds, events)
            if self.keep_last is not None:
                while len(self._last) > self.keep_last:
                    self._last.popitem(last=False)
        if self._fh is not None:
            self._write(drained)
            self._fh.write(f'{{"step":[{step},{start_ns},{end_ns}]}}\n')
            self._fh.flush()

    def on_clock(self, calibration: dict) -> None:
        start = self.meta.get("clock")
        if isinstance(start, dict) and "offset_ns" in start:
            self._clocks.append((start, calibration))

    def on_run_end(self, error: BaseException | None) -> None:
        self.error = error
        drained = self._drain()
        self._fold()
        if self._fh is not None:
            self._write(drained)
            end = {
                "error": f"{type(error).__name__}: {error}" if error is not None else None,
                "aggregates": self._aggregates_dict(),
            }
            self._fh.write(json.dumps({"end": end}, separators=(",", ":")) + "\n")
            self._fh.close()
            self._fh = None

    # -- draining ------------------------------------------------------------------------
    def _drain(self) -> list[tuple]:
        """Take every span the lanes appended so far (returned when streaming) and sort
        it: a span of a step not yet
        completed waits in ``_open``; one of a completed step (idle time a worker reported
        late) goes to the batch's late spans and to its step's kept events.

        A lane's thread appends to its list while this runs: the length is read once, the
        items before it copied, then deleted, each a single list operation that the
        interpreter does atomically (``L[i:j]`` and ``del L[i:j]`` beside ``L.append``),
        so a span appended meanwhile stays for the next drain."""
        drained: list[tuple] = []
        done = self._done
        for buf in self._buffers:
            n = len(buf)
            if not n:
                continue
            chunk = buf[:n]
            del buf[:n]
            if self._fh is not None:
                drained += chunk
            if done is None or min(map(_STEP, chunk)) > done:
                self._open += chunk
                continue
            self._open += [item for item in chunk if item[0] > done]
            for item in chunk:
                if item[0] <= done:
                    self._batch_late.append(item)
                    kept = self._first.get(item[0]) or self._last.get(item[0])
                    if kept is not None:
                        kept[1].append(item)
        if self._origin is None and self._open:
            self._origin = min(map(_STEP, self._open))
        return drained

    def _take_open(self, step: int) -> list[tuple]:
        """The events of ``step`` (just completed) out of those of unfinished steps."""
        events = self._open
        if not events:
            return []
        if min(map(_STEP, events)) == max(map(_STEP, events)) == step:
            self._open = []
            return events
        mine = [item for item in events if item[0] == step]
        # A step before this one that never completed (a failed run, resumed): kept
        # among the timeline's events, not folded into the aggregates.
        self._incomplete.extend(item for item in events if item[0] < step)
        self._open = [item for item in events if item[0] > step]
        return mine

    def _fold(self) -> None:
        if self.aggregates is not None and (self._batch or self._batch_late):
            self.aggregates.fold(self._batch, self._batch_events, self._batch_late)
        self._batch, self._batch_events, self._batch_late = [], [], []

    # -- the stream ----------------------------------------------------------------------
    def _open_stream(self, run: RunInfo) -> None:
        assert self.stream is not None  # called only with a stream
        if self._runs == 0:
            self.stream.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.stream, "w", encoding="utf-8")
            self._fh.write(stream_header(self.lanes, self.graph, self.executor, self.meta))
        else:
            self._fh = open(self.stream, "a", encoding="utf-8")
            line = {"run": {"graph": run.graph, "executor": run.executor, "meta": run.meta}}
            self._fh.write(json.dumps(line, separators=(",", ":")) + "\n")
        self._fh.flush()

    def _quote(self, text: str) -> str:
        quoted = self._json.get(text)
        if quoted is None:
            if len(self._json) >= _JSON_CACHE_LIMIT:
                self._json.clear()
            quoted = self._json[text] = json.dumps(text)
        return quoted

    def _write(self, drained: list[tuple]) -> None:
        assert self._fh is not None  # called only while the stream is open
        q = self._quote
        self._fh.write(
            "".join(
                f"[{s},{lane},{q(task)},{q(kind)},{t0},{t1},{q(detail)}]\n"
                for s, lane, task, kind, t0, t1, detail in drained
            )
        )

    # -- the timeline --------------------------------------------------------------------
    def _aggregates_dict(self) -> dict[str, Any] | None:
        if self.aggregates is None:
            return None
        out = self.aggregates.to_dict()
        out["window"] = {"keep_first": self.keep_first, "keep_last": self.keep_last}
        return out

    def description(self) -> RunDescription:
        """The typed description of the recorded run (of the latest run, when several
        appended to this recording).

        Raises:
            ValueError: a stated fact has the wrong type (the field is named)."""
        return RunDescription.from_meta(self.meta)

    def _device_time(self, start: int, end: int) -> tuple[int, int]:
        """A device span moved by the drift its run's two clock calibrations measured
        (linear between them; spans were converted with the first). A drift within the
        calibrations' uncertainty is not applied."""
        for first, last in self._clocks:
            h0, h1 = first["host_ns"], last["host_ns"]
            drift = last["offset_ns"] - first["offset_ns"]
            if abs(drift) <= max(first["uncertainty_ns"], last["uncertainty_ns"]):
                continue  # not measurable: moving spans by it would only add noise
            if h0 <= start <= h1 and h1 > h0:
                return (
                    start + drift * (start - h0) // (h1 - h0),
                    end + drift * (end - h0) // (h1 - h0),
                )
        return start, end

    def timeline(self) -> Timeline:
        """The kept window as a :class:`Timeline`, with the statistics of every step in
        ``aggregates`` (a failed run's included: the events of its unfinished step)."""
        self._drain()
        self._fold()
        rows: list[tuple] = list(self._incomplete)
        steps = []
        for bounds, kept in [*self._first.values(), *self._last.values()]:
            steps.append(bounds)
            rows += kept
        rows += self._open
        value = _KIND_VALUE.get
        run = self.description()
        roles = run.lane_roles
        device_lanes = {i for i, name in enumerate(self.lanes) if roles.get(name) == "queue"}
        events = []
        for s, lane, t, k, t0, t1, d in rows:
            if lane in device_lanes and self._clocks:
                t0, t1 = self._device_time(t0, t1)
            events.append(Event(s, lane, t, value(k, k), t0, t1, d))
        events.sort(key=lambda e: (e.start_ns, e.lane))
        steps.sort()
        clock = None
        if self._clocks:
            first, last = self._clocks[-1]
            span_s = max(last["host_ns"] - first["host_ns"], 1) * 1e-9
            clock = {
                "start": first,
                "end": last,
                "drift_ns": last["offset_ns"] - first["offset_ns"],
                "drift_ppm": (last["offset_ns"] - first["offset_ns"]) / span_s * 1e-3,
                # what the correction leaves: the looser of the two calibrations
                "residual_ns": max(first["uncertainty_ns"], last["uncertainty_ns"]),
            }
        error = f"{type(self.error).__name__}: {self.error}" if self.error is not None else None
        return Timeline(
            lanes=list(self.lanes),
            events=events,
            steps=steps,
            graph=self.graph,
            executor=self.executor,
            run=run,
            clock=clock,
            error=error,
            aggregates=self._aggregates_dict(),
        )
