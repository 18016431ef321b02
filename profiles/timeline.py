"""Timelines: what every lane did, as events on one clock, saved to and loaded from JSON.

An event is ``(step, lane, task, kind, start_ns, end_ns, detail)``: ``lane`` indexes
``Timeline.lanes`` (a thread name, or the OpenCL queue), ``kind`` is one of
``taskgraph.SpanKind``'s values, times are integer nanoseconds on the host's monotonic
clock. The JSON keeps integers as integers, so a save and load loses nothing.

A recorded timeline holds the events of the steps its recorder kept (a window, see
:class:`~profiles.Recorder`) and, under ``aggregates``, statistics of every step of the
run (:mod:`profiles.aggregate`), and under ``run`` the typed description of the run
(:class:`~profiles.run.RunDescription`). Files of versions 1 (no aggregates) and 2 (the
description as a free-form ``meta`` mapping) still load. A recorder can also stream every
event to a JSON-lines file (:data:`STREAM_FORMAT`, see ``docs/timelines.md``);
:meth:`Timeline.load` reads those too.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .run import RunDescription

FORMAT = "hetsim-timeline"
VERSION = 3
#: Versions :meth:`Timeline.from_dict` reads: 1 had no ``aggregates``; 1 and 2 kept the
#: run's description, its clock correction and its error in one ``meta`` mapping.
READABLE_VERSIONS = (1, 2, 3)
STREAM_FORMAT = "hetsim-timeline-stream"
STREAM_VERSION = 1
COLUMNS = ["step", "lane", "task", "kind", "start_ns", "end_ns", "detail"]


@dataclass(frozen=True)
class Event:
    """One span of one lane. Times in ns on the host clock."""

    step: int
    lane: int
    task: str
    kind: str
    start_ns: int
    end_ns: int
    detail: str = ""

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns


@dataclass
class Timeline:
    """Events of a run, the lane names, step boundaries and the run's description.

    Attributes:
        lanes: lane names; ``Event.lane`` indexes this list.
        events: sorted by start time.
        steps: ``(step, start_ns, end_ns)`` of every completed step.
        graph, executor: names from the run.
        run: what the run was (scene, device, memory, workers, its graph, ...).
        clock: the device clock's drift between the run's start and end and the
            residual uncertainty (``start``, ``end``, ``drift_ns``, ``drift_ppm``,
            ``residual_ns``; :class:`~profiles.Recorder` moved device spans by it), or
            None (no device, or no second calibration).
        error: ``"Type: message"`` of the failure that ended the run, or None.
        aggregates: statistics of every step of the run, kept or not
            (:meth:`profiles.aggregate.RunAggregates.to_dict`), or None.
    """

    lanes: list[str]
    events: list[Event] = field(default_factory=list)
    steps: list[tuple[int, int, int]] = field(default_factory=list)
    graph: str = ""
    executor: str = ""
    run: RunDescription = field(default_factory=RunDescription)
    clock: dict[str, Any] | None = None
    error: str | None = None
    aggregates: dict[str, Any] | None = None

    # -- the window -----------------------------------------------------------------
    @property
    def trimmed(self) -> bool:
        """Whether the run had completed steps this timeline does not keep (its
        aggregates count more steps than it has)."""
        return self.aggregates is not None and self.aggregates["steps"] > len(self.steps)

    def kept_steps_text(self) -> str:
        """The numbers of the kept completed steps as ranges: ``"0-19, 9500-9999"``."""
        numbers = sorted(s for s, _, _ in self.steps)
        if not numbers:
            return "none"
        ranges, first, last = [], numbers[0], numbers[0]
        for n in numbers[1:]:
            if n != last + 1:
                ranges.append((first, last))
                first = n
            last = n
        ranges.append((first, last))
        return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in ranges)

    def only_steps(self, first: int, last: int) -> Timeline:
        """A copy with the events and steps numbered ``first`` to ``last`` only (the
        aggregates still describe the whole run)."""
        return Timeline(
            lanes=list(self.lanes),
            events=[e for e in self.events if first <= e.step <= last],
            steps=[s for s in self.steps if first <= s[0] <= last],
            graph=self.graph,
            executor=self.executor,
            run=self.run,
            clock=self.clock,
            error=self.error,
            aggregates=self.aggregates,
        )

    # -- selection ------------------------------------------------------------------
    def lane_index(self, name: str) -> int:
        try:
            return self.lanes.index(name)
        except ValueError:
            raise KeyError(f"no lane {name!r}; lanes are {self.lanes}") from None

    def of_step(self, step: int) -> list[Event]:
        return [e for e in self.events if e.step == step]

    def step_durations_ms(self) -> list[float]:
        return [(end - start) * 1e-6 for _, start, end in self.steps]

    # -- JSON -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "graph": self.graph,
            "executor": self.executor,
            "lanes": list(self.lanes),
            "run": self.run.to_dict(),
            "clock": self.clock,
            "error": self.error,
            "steps": [list(s) for s in self.steps],
            "columns": list(COLUMNS),
            "events": [
                [e.step, e.lane, e.task, e.kind, e.start_ns, e.end_ns, e.detail]
                for e in self.events
            ],
            "aggregates": self.aggregates,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Timeline:
        if data.get("format") != FORMAT:
            raise ValueError(f"not a hetsim timeline (format={data.get('format')!r})")
        if data.get("version") not in READABLE_VERSIONS:
            raise ValueError(
                f"timeline version {data.get('version')!r} is not one of {READABLE_VERSIONS}"
            )
        lanes = list(data["lanes"])
        events = [_event(i, row, len(lanes)) for i, row in enumerate(data["events"])]
        if data["version"] >= 3:
            run = RunDescription.from_dict(data.get("run") or {})
            clock, error = data.get("clock"), data.get("error")
        else:
            run, clock, error = described(data.get("meta") or {})
        return cls(
            lanes=lanes,
            events=events,
            steps=[tuple(s) for s in data["steps"]],
            graph=data.get("graph", ""),
            executor=data.get("executor", ""),
            run=run,
            clock=clock,
            error=error,
            aggregates=data.get("aggregates"),
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), separators=(",", ":")))
        return path

    @classmethod
    def load(cls, path: str | Path, steps: tuple[int, int] | None = None) -> Timeline:
        """Read a timeline JSON file or a recorder's event stream (JSON lines).

        Args:
            steps: ``(first, last)``: keep only the events and steps numbered ``first``
                to ``last`` (a stream is filtered as it is read, so a window of a long
                stream fits in memory).
        """
        path = Path(path)
        with open(path, encoding="utf-8") as fh:
            head = fh.read(len(STREAM_FORMAT) + 16)
        if f'"{STREAM_FORMAT}"' in head:
            return read_stream(path, steps)
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc})") from None
        out = cls.from_dict(data)
        return out.only_steps(*steps) if steps is not None else out


def described(meta: dict[str, Any]) -> tuple[RunDescription, dict | None, str | None]:
    """The description, clock correction and error held by a version 1 or 2 timeline's
    (or an event stream's) ``meta`` mapping."""
    clock = meta.get("clock")
    drift = clock if isinstance(clock, dict) and "drift_ns" in clock else None
    return RunDescription.from_meta(meta), drift, meta.get("error")


def _event(i: int, row: Any, n_lanes: int, where: str = "timeline event") -> Event:
    try:
        step, lane, task, kind, start, end, detail = row
    except (TypeError, ValueError):
        raise ValueError(f"{where} {i} is malformed: {row!r}") from None
    if not isinstance(lane, int) or not 0 <= lane < n_lanes:
        raise ValueError(f"{where} {i} names lane {lane} of {n_lanes}")
    return Event(step, lane, task, kind, start, end, detail)


# -- streams -------------------------------------------------------------------------
def stream_header(lanes, graph: str, executor: str, meta: dict[str, Any]) -> str:
    """The first line of an event stream (format first, so a reader can tell it from a
    timeline JSON file by its first bytes)."""
    head = {
        "format": STREAM_FORMAT,
        "version": STREAM_VERSION,
        "columns": list(COLUMNS),
        "graph": graph,
        "executor": executor,
        "lanes": list(lanes),
        "meta": meta,
    }
    return json.dumps(head, separators=(",", ":")) + "\n"


def read_stream(path: str | Path, steps: tuple[int, int] | None = None) -> Timeline:
    """A :class:`Timeline` from a recorder's event stream.

    Lines: the header (:func:`stream_header`); an event as a JSON array of
    :data:`COLUMNS`; ``{"step": [step, start_ns, end_ns]}`` when a step completed;
    ``{"run": {"graph", "executor", "meta"}}`` when a later run appended to the recording;
    ``{"end": {"error", "aggregates"}}`` when a run ended. Events are sorted by start
    time. A last line without its newline (the writer died while writing it) is left
    out; any other bad line is an error naming its number.

    Args:
        steps: ``(first, last)``: keep only the events and steps numbered so.
    """
    path = Path(path)
    lo, hi = steps if steps is not None else (None, None)
    events: list[Event] = []
    bounds: list[tuple[int, int, int]] = []
    aggregates = None
    error = None
    with open(path, encoding="utf-8") as fh:
        first = fh.readline()
        try:
            head = json.loads(first)
        except json.JSONDecodeError:
            head = None
        if not isinstance(head, dict) or head.get("format") != STREAM_FORMAT:
            raise ValueError(f"{path}: not a hetsim event stream")
        if head.get("version") != STREAM_VERSION:
            raise ValueError(
                f"{path}: event stream version {head.get('version')!r} is not {STREAM_VERSION}"
            )
        lanes = list(head["lanes"])
        graph, executor, meta = head.get("graph", ""), head.get("executor", ""), head["meta"]
        for number, line in enumerate(fh, start=2):
            if not line.endswith("\n"):
                break  # cut off mid-line: the run died while writing it
            try:
                row = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}: line {number} is not JSON ({exc})") from None
            if isinstance(row, list):
                # lo and hi are both set or both None
                if (
                    lo is not None
                    and hi is not None
                    and isinstance(row[0], int)
                    and not lo <= row[0] <= hi
                ):
                    continue
                events.append(_event(number, row, len(lanes), f"{path}: line"))
            elif isinstance(row, dict) and "step" in row:
                s = tuple(row["step"])
                if lo is None or lo <= s[0] <= hi:
                    bounds.append(s)
            elif isinstance(row, dict) and "run" in row:
                graph = row["run"].get("graph", graph)
                executor = row["run"].get("executor", executor)
                meta = {**meta, **row["run"].get("meta", {})}
            elif isinstance(row, dict) and "end" in row:
                aggregates = row["end"].get("aggregates", aggregates)
                error = row["end"].get("error")
            else:
                raise ValueError(f"{path}: line {number} is not an event stream line: {line!r}")
    run, clock, _ = described(meta)
    events.sort(key=lambda e: (e.start_ns, e.lane))
    return Timeline(lanes, events, bounds, graph, executor, run, clock, error or None, aggregates)
