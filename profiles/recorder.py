"""The recording observer: one buffer per lane, no lock, merged into a Timeline."""

from __future__ import annotations

from taskgraph.observer import Observer, RunInfo, SpanKind

from .timeline import Event, Timeline


class Recorder(Observer):
    """Records every span of a run.

    Each lane's thread appends to its own list, so the hot path takes no lock; the lists
    are merged, sorted by start time, when :meth:`timeline` is called. Several runs with
    the same lanes (a resumed run, say) append to one recording. Device spans are moved
    by the clock drift measured between the calibrations at each run's start and end
    (``meta["clock"]`` keeps both, the drift and the residual uncertainty).

    Args:
        device_times: read OpenCL profiling times for kernel and copy spans.
        meta: extra metadata for the timeline.
    """

    def __init__(self, device_times: bool = True, meta: dict | None = None):
        self.wants_device_times = device_times
        self.meta = dict(meta or {})
        self.lanes: list[str] = []
        self.graph = ""
        self.executor = ""
        self._buffers: list[list[tuple]] = []
        self._steps: list[tuple[int, int, int]] = []
        self.error: BaseException | None = None
        self._clocks: list[tuple[dict, dict]] = []  # per run: start and end calibrations

    def on_run_start(self, run: RunInfo) -> None:
        if self._buffers and list(run.lanes) != self.lanes:
            raise ValueError(
                f"this recorder holds lanes {self.lanes}; a run with lanes {list(run.lanes)} "
                "needs a recorder of its own"
            )
        if not self._buffers:
            self.lanes = list(run.lanes)
            self._buffers = [[] for _ in run.lanes]
        self.graph, self.executor = run.graph, run.executor
        self.meta.update(run.meta)

    def on_span(self, lane, step, task, kind, start_ns, end_ns, detail=""):
        self._buffers[lane].append((step, task, kind, start_ns, end_ns, detail))

    def on_step_end(self, step: int, start_ns: int, end_ns: int) -> None:
        self._steps.append((step, start_ns, end_ns))

    def on_clock(self, calibration: dict) -> None:
        start = self.meta.get("clock")
        if isinstance(start, dict) and "offset_ns" in start:
            self._clocks.append((start, calibration))

    def on_run_end(self, error: BaseException | None) -> None:
        self.error = error

    def _device_time(self, start: int, end: int) -> tuple[int, int]:
        """A device span moved by the drift its run's two clock calibrations measured
        (linear between them; spans were converted with the first)."""
        for first, last in self._clocks:
            h0, h1 = first["host_ns"], last["host_ns"]
            if h0 <= start <= h1 and h1 > h0:
                drift = last["offset_ns"] - first["offset_ns"]
                return (
                    start + drift * (start - h0) // (h1 - h0),
                    end + drift * (end - h0) // (h1 - h0),
                )
        return start, end

    def timeline(self) -> Timeline:
        """The recording so far, as a :class:`Timeline` (a failed run's included)."""
        roles = self.meta.get("lane_roles") or {}
        device_lanes = {i for i, name in enumerate(self.lanes) if roles.get(name) == "queue"}
        events = []
        for lane, buf in enumerate(self._buffers):
            for step, task, kind, start, end, detail in buf:
                if lane in device_lanes and self._clocks:
                    start, end = self._device_time(start, end)
                events.append(Event(step, lane, task, SpanKind(kind).value, start, end, detail))
        events.sort(key=lambda e: (e.start_ns, e.lane))
        meta = dict(self.meta)
        if self._clocks:
            first, last = self._clocks[-1]
            span_s = max(last["host_ns"] - first["host_ns"], 1) * 1e-9
            meta["clock"] = {
                "start": first,
                "end": last,
                "drift_ns": last["offset_ns"] - first["offset_ns"],
                "drift_ppm": (last["offset_ns"] - first["offset_ns"]) / span_s * 1e-3,
                # what the correction leaves: the looser of the two calibrations
                "residual_ns": max(first["uncertainty_ns"], last["uncertainty_ns"]),
            }
        if self.error is not None:
            meta["error"] = f"{type(self.error).__name__}: {self.error}"
        return Timeline(
            lanes=list(self.lanes),
            events=events,
            steps=list(self._steps),
            graph=self.graph,
            executor=self.executor,
            meta=meta,
        )
