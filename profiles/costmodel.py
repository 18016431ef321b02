"""Cost models fitted from a recorded timeline, for ``taskgraph.replay``'s executor.

:func:`fit_costs` reads a threaded-executor timeline and returns a :class:`FittedCosts`
(it implements ``taskgraph.replay.CostModel``):

* per task, the quantiles of its work per step (a CPU task's compute time, a GPU task's
  device time: its kernels', copies' and maps' spans on the queue lane), of its dispatch
  time on the control thread (GPU tasks), the median device time of each of its commands,
  and how long after its dispatch started its first command started on an idle queue;
* the scheduling overheads (``taskgraph.replay.Overheads``): wake-up latencies of the
  threads, the control thread's loop, the wait's return, the gaps between device
  commands and between steps, each the median of what the timeline shows;
* the link: bandwidth and latency by least squares over the copies' bytes (from
  ``meta["graph"]["handles"]``) against their median device times, one point per copy
  task; None when the timeline has no copies (``link_note`` says so, and a replay must
  take the link from a machine description).

Where threads shared the host's cores with each other and with the device (PoCL's CPU
device on a small machine), pass ``host_cores`` and ``device_host_threads``: every span's
duration is then converted to the work it would have taken alone, assuming processor
sharing (while ``D`` host threads were busy, each progressed at ``min(1, host_cores /
D)``), which the replay applies again under its own schedule.

Times are seconds in the API, µs in the JSON (:meth:`FittedCosts.save`).
"""

from __future__ import annotations

import json
import math
import random
import re
from bisect import bisect_left
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from taskgraph import GPU_LANE_NAME, QUEUE_LANE_NAME
from taskgraph.replay import Link, Overheads, label_bytes

from .stats import default_skip_steps, measured_steps
from .timeline import Event, Timeline

FORMAT = "hetsim-costmodel"
VERSION = 1

#: Percentiles kept of each task's work and dispatch time per step (finer in the tail, so
#: that a rare preemption is drawn as rarely as it happened).
QUANTILES = (0, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 95, 98, 100)
_MEDIAN = QUANTILES.index(50)
_P10, _P90 = QUANTILES.index(10), QUANTILES.index(90)

#: How a replay varies costs from step to step (:attr:`FittedCosts.variability`).
VARIABILITIES = ("median", "sample", "steps")

#: Kinds of the memory plan's tasks, by name prefix (``map:x``, ``d2h:x[0/2]``).
SYNC_PREFIXES = ("map", "unmap", "h2d", "d2h")
_PART_TASK = re.compile(r"^(?P<family>.*)\[(?P<i>\d+)\]$")


@dataclass
class TaskCost:
    """What one task cost per step, at the recorded speed, in µs.

    Attributes:
        kind: ``cpu``, ``kernel``, ``map``, ``unmap``, ``h2d`` or ``d2h``.
        work_us: the :data:`QUANTILES` of its work per step: compute time (CPU tasks) or
            device time (GPU tasks).
        dispatch_us: the :data:`QUANTILES` of its dispatch time per step (GPU tasks).
        commands: its device commands in queue order as ``[label, kind, median µs]``.
        launch_us: median time from its dispatch's start to its first command's start,
            when the queue was idle; None when never seen so.
        steps: how many steps it was measured in.
        work_by_step_us: its work in each measured step (``FittedCosts.step_numbers``
            order; None where it did not run).
        dispatch_by_step_us: likewise its dispatch time (GPU tasks).
    """

    kind: str
    work_us: list[float]
    dispatch_us: list[float] | None = None
    commands: list[list[Any]] = field(default_factory=list)
    launch_us: float | None = None
    steps: int = 0
    work_by_step_us: list[float | None] = field(default_factory=list)
    dispatch_by_step_us: list[float | None] = field(default_factory=list)

    @property
    def median_us(self) -> float:
        return self.work_us[_MEDIAN]

    @property
    def spread_us(self) -> tuple[float, float]:
        """``(p10, p90)`` of the work per step."""
        return self.work_us[_P10], self.work_us[_P90]

    def rescaled(self, factor: float, fixed_us: float = 0.0) -> TaskCost:
        """The same task with its work (and its commands) above ``fixed_us`` times
        ``factor``: ``fixed + (w - fixed) * factor`` for each figure ``w`` (µs)."""

        def f(v: float) -> float:
            return fixed_us + (v - fixed_us) * factor if v > fixed_us else v

        return replace(
            self,
            work_us=[f(v) for v in self.work_us],
            commands=[[lab, k, us * factor] for lab, k, us in self.commands],
            work_by_step_us=[None if v is None else f(v) for v in self.work_by_step_us],
        )


@dataclass
class FittedCosts:
    """A cost model fitted from a timeline (see the module docstring).

    Attributes:
        tasks: task name -> :class:`TaskCost`.
        overheads: the fitted ``taskgraph.replay.Overheads`` (seconds).
        link: the fitted link, or None when the timeline had no copies.
        link_note: how the link was fitted, or why there is none.
        map_us: median device time of a map or unmap command (µs), for map tasks the
            recording did not have; None when it had none.
        sync_dispatch_us: median dispatch time (µs) of the recording's tasks by group
            (``map``, ``unmap``, ``copy``, ``kernel``), for inserted tasks it did not have:
            a copy it did not have costs what its copies cost, else what its maps cost
            (both enqueue a command on a host pointer; an unmap only releases one).
        recorded: what the timeline was (memory mode, workers, device, scene, steps, its
            median step in ms, the host sharing assumed in the fit).
        variability: how the cost of a task varies from step to step (draws are
            reproducible from ``seed``): ``median`` (never: its median), ``sample``
            (drawn from its recorded quantiles, independently of the other tasks), or
            ``steps`` (each replayed step takes every task's cost, and the overheads,
            from one recorded step drawn at random: a step slowed down as a whole, by a
            busy machine, stays so).
        step_numbers: the measured steps of the recording, in order.
        overheads_by_step: per measured step, the overheads fitted from that step alone
            (field name -> s; fields with no sample in the step are left out).
    """

    tasks: dict[str, TaskCost]
    overheads: Overheads = field(default_factory=Overheads)
    link: Link | None = None
    link_note: str = ""
    map_us: float | None = None
    sync_dispatch_us: dict[str, float] = field(default_factory=dict)
    recorded: dict[str, Any] = field(default_factory=dict)
    variability: str = "median"
    seed: int = 0
    step_numbers: list[int] = field(default_factory=list)
    overheads_by_step: list[dict[str, float]] = field(default_factory=list)

    # -- taskgraph.replay.CostModel --------------------------------------------------------
    def _recorded_index(self, step: int) -> int:
        """The recorded step (an index into :attr:`step_numbers`) replayed step ``step``
        takes its costs from under ``steps`` variability."""
        return random.Random(f"{self.seed}:step:{step}").randrange(len(self.step_numbers))

    def _pick(
        self, quantiles: list[float], by_step: list[float | None], key: str, step: int
    ) -> float:
        if self.variability == "sample":
            u = random.Random(f"{self.seed}:{key}:{step}").random()
            return float(np.interp(100.0 * u, QUANTILES, quantiles))
        if self.variability == "steps" and by_step and len(by_step) == len(self.step_numbers):
            value = by_step[self._recorded_index(step)]
            if value is not None:
                return value
        return quantiles[_MEDIAN]

    def work_s(self, task: str, kind: str, step: int) -> float | None:
        tc = self.tasks.get(task)
        if tc is None or tc.kind != "cpu":
            return None
        return self._pick(tc.work_us, tc.work_by_step_us, task, step) * 1e-6

    def dispatch_s(self, task: str, kind: str, step: int) -> float | None:
        tc = self.tasks.get(task)
        if tc is not None and tc.dispatch_us:
            pick = self._pick(tc.dispatch_us, tc.dispatch_by_step_us, "dispatch:" + task, step)
            return pick * 1e-6
        order = {
            "map": ("map", "copy", "unmap"),
            "unmap": ("unmap", "map", "copy"),
            "h2d": ("copy", "map", "unmap"),
            "d2h": ("copy", "map", "unmap"),
        }.get(kind, ("kernel",))
        for key in order:
            if key in self.sync_dispatch_us:
                return self.sync_dispatch_us[key] * 1e-6
        return None

    def commands(self, task: str, kind: str, step: int) -> list[tuple[str, str, float]] | None:
        tc = self.tasks.get(task)
        if tc is not None and tc.commands:
            scale = 1.0
            if self.variability != "median" and tc.median_us > 0:
                scale = self._pick(tc.work_us, tc.work_by_step_us, task, step) / tc.median_us
            return [(lab, k, us * scale * 1e-6) for lab, k, us in tc.commands]
        if kind in ("map", "unmap") and self.map_us is not None:
            return [("", "map", self.map_us * 1e-6)]
        return None

    def launch_s(self, task: str) -> float | None:
        tc = self.tasks.get(task)
        return None if tc is None or tc.launch_us is None else tc.launch_us * 1e-6

    def overheads_for(self, step: int) -> Overheads:
        """The overheads of replayed step ``step``: those of the recorded step it draws
        under ``steps`` variability (fields that step has no sample of: the medians)."""
        if self.variability != "steps" or len(self.overheads_by_step) != len(self.step_numbers):
            return self.overheads
        if not self.step_numbers:
            return self.overheads
        own = self.overheads_by_step[self._recorded_index(step)]
        return replace(self.overheads, **own) if own else self.overheads

    # -- variants ------------------------------------------------------------------------
    def with_variability(self, variability: str, seed: int = 0) -> FittedCosts:
        """The same model with another :attr:`variability` (``median``, ``sample`` or
        ``steps``) and ``seed``."""
        if variability not in VARIABILITIES:
            raise ValueError(
                f"variability must be one of {', '.join(VARIABILITIES)}, got {variability!r}"
            )
        return replace(self, variability=variability, seed=seed)

    def repartitioned(
        self,
        names: Iterable[str],
        scaling: Mapping[str, float] | None = None,
        fixed_us: float | None = None,
    ) -> FittedCosts:
        """Costs for a graph whose task families (``family[i]``, ``i`` = 0..n-1) have
        other sizes than the recorded graph's: a graph built for another worker count.

        Each part of a family costs a fixed ``f`` (calling the task: ``fixed_us``, by
        default the median of the recording's cheapest CPU task, which bounds it) plus a
        share of the family's work. A family of ``n1`` recorded parts, the mean of which
        costs ``c``, rebuilt with ``n2`` parts costs per part ``f + (c - f) * (n1 / n2)
        * (n2 / n1) ** alpha`` with ``alpha = scaling.get(family, 0)``: 0 when the
        family's work stays the same however it is split, 1 when each part's work does
        (the total grows with the parts). Tasks outside such families keep their costs.
        """
        scaling = scaling or {}
        if fixed_us is None:
            cpu = [tc.median_us for tc in self.tasks.values() if tc.kind == "cpu"]
            fixed_us = min(cpu) if cpu else 0.0
        names = list(names)
        wanted: dict[str, list[str]] = defaultdict(list)
        for n in names:
            m = _PART_TASK.match(n)
            if m:
                wanted[m["family"]].append(n)
        recorded: dict[str, list[str]] = defaultdict(list)
        for n in self.tasks:
            m = _PART_TASK.match(n)
            if m:
                recorded[m["family"]].append(n)
        tasks = dict(self.tasks)
        for fam, new in wanted.items():
            old = recorded.get(fam)
            if not old or len(old) == len(new):
                continue
            n1, n2 = len(old), len(new)
            factor = (n1 / n2) * (n2 / n1) ** float(scaling.get(fam, 0.0))
            mean = _mean_cost([self.tasks[o] for o in old])
            fixed = min(fixed_us, mean.median_us) if mean.kind == "cpu" else 0.0
            for o in old:
                tasks.pop(o, None)
            for n in new:
                tasks[n] = mean.rescaled(factor, fixed)
        return replace(self, tasks=tasks)

    # -- JSON -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "quantiles": list(QUANTILES),
            "recorded": self.recorded,
            "variability": self.variability,
            "seed": self.seed,
            "overheads_us": {
                f.name[:-2] + "_us": getattr(self.overheads, f.name) * 1e6
                for f in fields(self.overheads)
            },
            "link": None
            if self.link is None
            else {"bandwidth_gb_s": self.link.bandwidth_gb_s, "latency_us": self.link.latency_us},
            "link_note": self.link_note,
            "map_us": self.map_us,
            "sync_dispatch_us": self.sync_dispatch_us,
            "tasks": {
                name: {
                    "kind": t.kind,
                    "work_us": t.work_us,
                    "dispatch_us": t.dispatch_us,
                    "commands": t.commands,
                    "launch_us": t.launch_us,
                    "steps": t.steps,
                    "work_by_step_us": t.work_by_step_us,
                    "dispatch_by_step_us": t.dispatch_by_step_us,
                }
                for name, t in self.tasks.items()
            },
            "step_numbers": self.step_numbers,
            "overheads_by_step_us": [
                {k[:-2] + "_us": v * 1e6 for k, v in own.items()} for own in self.overheads_by_step
            ],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FittedCosts:
        if data.get("format") != FORMAT:
            raise ValueError(f"not a hetsim cost model (format={data.get('format')!r})")
        if data.get("version") != VERSION:
            raise ValueError(f"cost model version {data.get('version')!r} is not {VERSION}")
        if list(data.get("quantiles", [])) != list(QUANTILES):
            raise ValueError(f"cost model quantiles {data.get('quantiles')!r} are not {QUANTILES}")
        ov = data.get("overheads_us", {})
        overheads = Overheads(
            **{f.name: float(ov.get(f.name[:-2] + "_us", 0.0)) * 1e-6 for f in fields(Overheads)}
        )
        link = data.get("link")
        return cls(
            tasks={
                name: TaskCost(
                    kind=t["kind"],
                    work_us=[float(v) for v in t["work_us"]],
                    dispatch_us=None
                    if t.get("dispatch_us") is None
                    else [float(v) for v in t["dispatch_us"]],
                    commands=[list(c) for c in t.get("commands", [])],
                    launch_us=t.get("launch_us"),
                    steps=int(t.get("steps", 0)),
                    work_by_step_us=list(t.get("work_by_step_us", [])),
                    dispatch_by_step_us=list(t.get("dispatch_by_step_us", [])),
                )
                for name, t in data["tasks"].items()
            },
            step_numbers=[int(n) for n in data.get("step_numbers", [])],
            overheads_by_step=[
                {k[:-3] + "_s": float(v) * 1e-6 for k, v in own.items()}
                for own in data.get("overheads_by_step_us", [])
            ],
            overheads=overheads,
            link=None if link is None else Link(link["bandwidth_gb_s"], link["latency_us"]),
            link_note=data.get("link_note", ""),
            map_us=data.get("map_us"),
            sync_dispatch_us=dict(data.get("sync_dispatch_us", {})),
            recorded=dict(data.get("recorded", {})),
            variability=data.get("variability", "median"),
            seed=int(data.get("seed", 0)),
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> FittedCosts:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc})") from None
        return cls.from_dict(data)

    def summary(self) -> dict[str, Any]:
        """A short description for a predicted timeline's metadata."""
        return {
            "recorded": self.recorded,
            "variability": self.variability,
            "link": None
            if self.link is None
            else {"bandwidth_gb_s": self.link.bandwidth_gb_s, "latency_us": self.link.latency_us},
            "link_note": self.link_note,
            "overheads_us": self.to_dict()["overheads_us"],
            "tasks": len(self.tasks),
        }


def _sync_group(kind: str) -> str | None:
    """The group of :attr:`FittedCosts.sync_dispatch_us` a task kind belongs to."""
    return {"map": "map", "unmap": "unmap", "h2d": "copy", "d2h": "copy", "kernel": "kernel"}.get(
        kind
    )


def _mean_cost(costs: list[TaskCost]) -> TaskCost:
    first = costs[0]
    work = [float(np.mean([c.work_us[i] for c in costs])) for i in range(len(QUANTILES))]
    dispatch = None
    if all(c.dispatch_us for c in costs):
        dispatch = [
            float(np.mean([cast(list[float], c.dispatch_us)[i] for c in costs]))  # all set
            for i in range(len(QUANTILES))
        ]
    commands = []
    if all(len(c.commands) == len(first.commands) for c in costs):
        for i, (lab, k, _) in enumerate(first.commands):
            commands.append([lab, k, float(np.mean([c.commands[i][2] for c in costs]))])
    launches = [c.launch_us for c in costs if c.launch_us is not None]
    by_step: list[float | None] = []
    if all(len(c.work_by_step_us) == len(first.work_by_step_us) for c in costs):
        for i in range(len(first.work_by_step_us)):
            values = cast(
                list[float],
                [c.work_by_step_us[i] for c in costs if c.work_by_step_us[i] is not None],
            )
            by_step.append(float(np.mean(values)) if values else None)
    return TaskCost(
        kind=first.kind,
        work_us=work,
        dispatch_us=dispatch,
        commands=commands,
        launch_us=float(np.median(launches)) if launches else None,
        steps=min(c.steps for c in costs),
        work_by_step_us=by_step,
    )


# -- fitting ------------------------------------------------------------------------------
def _quantiles(values: list[float]) -> list[float]:
    return [float(v) for v in np.percentile(np.asarray(values, dtype=float), QUANTILES)]


def _median(values: list[float], default: float = 0.0) -> float:
    return float(np.median(values)) if values else default


class _Sharing:
    """The processor-sharing rate of one step's recorded spans, integrated: ``work(s, e)``
    is the work (s) a span ``[s, e)`` (ns) did at the recorded sharing."""

    def __init__(self, demands: list[tuple[int, int, int]], host_cores: int | None):
        self.host_cores = host_cores
        if host_cores is None:
            return
        delta: dict[int, int] = defaultdict(int)
        for s, e, d in demands:
            if e > s and d > 0:
                delta[s] += d
                delta[e] -= d
        self.times = sorted(delta)
        self.cumulative = [0.0]
        level = 0
        for i, t in enumerate(self.times[:-1]):
            level += delta[t]
            rate = min(1.0, host_cores / level) if level > 0 else 1.0
            self.cumulative.append(self.cumulative[-1] + rate * (self.times[i + 1] - t))

    def _at(self, t: int) -> float:
        times = self.times
        if not times or t <= times[0]:
            return float(t - (times[0] if times else 0))
        i = bisect_left(times, t)
        if i < len(times) and times[i] == t:
            return self.cumulative[i]
        if i >= len(times):
            return self.cumulative[-1] + (t - times[-1])
        # inside piece i-1: interpolate
        t0, t1 = times[i - 1], times[i]
        c0, c1 = self.cumulative[i - 1], self.cumulative[i]
        return c0 + (c1 - c0) * (t - t0) / (t1 - t0)

    def work(self, start: int, end: int, demand: int) -> float:
        if self.host_cores is None or demand <= 0:
            return (end - start) * 1e-9
        return max(0.0, self._at(end) - self._at(start)) * 1e-9


def task_kinds(timeline: Timeline) -> dict[str, str]:
    """Each task of the graph that ran (``meta["tasks"]``) with its replay kind:
    ``cpu``, ``kernel``, or the inserted task's kind (``meta["inserted"]``)."""
    meta = timeline.meta
    inserted = {row[0]: row[1] for row in meta.get("inserted", [])}
    out = {}
    for name, affinity in meta.get("tasks", {}).items():
        if affinity == "cpu":
            out[name] = "cpu"
        elif name in inserted:
            out[name] = inserted[name]
        else:
            prefix = name.split(":", 1)[0]
            out[name] = prefix if ":" in name and prefix in SYNC_PREFIXES else "kernel"
    return out


def fit_costs(
    timeline: Timeline,
    skip_steps: int | None = None,
    host_cores: int | None = None,
    device_host_threads: int = 0,
    python_gil: bool = False,
) -> FittedCosts:
    """Fit a :class:`FittedCosts` to a threaded-executor timeline.

    Args:
        timeline: a recording whose ``meta`` has ``tasks`` (and ``graph`` with handle
            sizes, for the link).
        skip_steps: steps numbered below it are left out (default:
            ``profiles.default_skip_steps``, the first step as warm-up).
        host_cores: cores the recorded threads shared (None: they did not share).
        device_host_threads: host threads a device command occupied while it ran (PoCL's
            CPU device: its thread cap; 0 for a GPU).
        python_gil: the recorded threads shared one interpreter lock (hetsim's executors
            on CPython): a CPU task whose end came just after another thread let go of
            the lock probably waited for it, so its compute time is taken as the median
            of its other steps' (within what the timeline allows: no shorter than the
            time to the start of that thread's hold, no longer than the span); see
            :data:`GIL_HANDOFF_NS`.

    Raises:
        ValueError: for a timeline the fit cannot use (no task metadata, a serial
            executor's recording, no measured step).
    """
    meta = timeline.meta
    if "tasks" not in meta:
        raise ValueError(
            f"timeline meta has no 'tasks': its graph was not recorded (meta keys: {sorted(meta)})"
        )
    if GPU_LANE_NAME not in timeline.lanes:
        raise ValueError(
            f"timeline lanes {timeline.lanes} have no {GPU_LANE_NAME!r} lane: only threaded "
            "executor recordings can be fitted (a serial recording's dispatch spans include "
            "the device time)"
        )
    if skip_steps is None:
        skip_steps = default_skip_steps(timeline)
    steps = measured_steps(timeline, skip_steps)
    if not steps:
        raise ValueError(f"timeline has no completed step numbered {skip_steps} or more")
    kinds = task_kinds(timeline)
    control = timeline.lanes.index(GPU_LANE_NAME)
    queue = timeline.lanes.index(QUEUE_LANE_NAME) if QUEUE_LANE_NAME in timeline.lanes else -1
    roles = meta.get("lane_roles", {})
    workers = [
        i
        for i, name in enumerate(timeline.lanes)
        if roles.get(name) == "worker" or (not roles and name.startswith("cpu-worker-"))
    ]
    by_step: dict[int, list[Event]] = defaultdict(list)
    numbers = {s for s, _, _ in steps}
    for e in timeline.events:
        if e.step in numbers:
            by_step[e.step].append(e)

    def demand(e: Event) -> int:
        if e.kind in ("cpu", "dispatch"):
            return 1
        if e.lane == queue and e.kind == "gpu_kernel":
            return device_host_threads
        if e.lane == queue and e.kind in ("copy", "map"):
            return min(1, device_host_threads)
        return 0

    work: dict[str, list[float]] = defaultdict(list)
    dispatch: dict[str, list[float]] = defaultdict(list)
    cpu_spans: dict[str, list[tuple[int, float, float, bool]]] = defaultdict(list)
    work_by_step: dict[str, dict[int, float]] = defaultdict(dict)
    dispatch_by_step: dict[str, dict[int, float]] = defaultdict(dict)
    commands: dict[str, list[list[tuple[str, str, float]]]] = defaultdict(list)
    launch: dict[str, list[float]] = defaultdict(list)
    per_step: list[_OverheadSamples] = []
    for index, (step, start, end) in enumerate(steps):
        evs = sorted(by_step.get(step, []), key=lambda e: (e.start_ns, e.end_ns))
        # Overheads are intervals of a thread running the scheduler's own code: found
        # first, they count as host demand (1) beside the spans, then are deflated.
        found = _step_overheads(evs, start, end, control, queue, workers)
        demands = [(e.start_ns, e.end_ns, demand(e)) for e in evs]
        demands += [(s, e, 1) for key, s, e, _ in found if key not in _DEVICE_OVERHEADS]
        sharing = _Sharing(demands, host_cores)
        own = _OverheadSamples()
        for key, a, b, count in found:
            own.add(key, sharing.work(a, b, 0 if key in _DEVICE_OVERHEADS else 1), count, b - a)
        per_step.append(own)
        per_work: dict[str, float] = defaultdict(float)
        per_dispatch: dict[str, float] = defaultdict(float)
        device: dict[str, list[Event]] = defaultdict(list)
        dispatch_span: dict[str, tuple[int, int]] = {}
        held = _gil_holds(evs, start, end, control, workers) if python_gil else {}
        for e in evs:
            if e.kind == "cpu":
                lower = _gil_delayed_from(e, held) if python_gil else None
                whole = sharing.work(e.start_ns, e.end_ns, 1)
                least = whole if lower is None else sharing.work(e.start_ns, lower, 1)
                cpu_spans[e.task].append((index, least, whole, lower is not None))
            elif e.kind == "dispatch" and e.lane == control:
                per_dispatch[e.task] += sharing.work(e.start_ns, e.end_ns, 1)
                dispatch_span[e.task] = (e.start_ns, e.end_ns)
            elif e.lane == queue and e.kind in ("gpu_kernel", "copy", "map"):
                device[e.task].append(e)
        for task, spans in device.items():
            cmds = [
                (e.detail, e.kind, sharing.work(e.start_ns, e.end_ns, demand(e))) for e in spans
            ]
            commands[task].append(cmds)
            per_work[task] += sum(c[2] for c in cmds)
        for task, w in per_work.items():
            work_by_step[task][index] = w
        for task, w in per_dispatch.items():
            dispatch[task].append(w)
            dispatch_by_step[task][index] = w
        # launch: from a task's dispatch start to its first command, on an idle queue
        previous_end = None
        seen: set[str] = set()
        for e in sorted((e for s in device.values() for e in s), key=lambda e: e.start_ns):
            d = dispatch_span.get(e.task)
            if e.task not in seen and d is not None:
                seen.add(e.task)
                if previous_end is None or previous_end <= d[0]:
                    launch[e.task].append((e.start_ns - d[0]) * 1e-9)
            previous_end = e.end_ns
    for task, instances in cpu_spans.items():
        clean = [whole for _, _, whole, delayed in instances if not delayed]
        if clean:
            typical = _median(clean)
        else:  # every end waited for the lock: somewhere between the bounds
            typical = _median([(least + whole) / 2 for _, least, whole, _ in instances])
        for index, least, whole, delayed in instances:
            value = min(whole, max(least, typical)) if delayed else whole
            work_by_step[task][index] = work_by_step[task].get(index, 0.0) + value
    for task, values in work_by_step.items():
        work[task] = list(values.values())
    everything = _OverheadSamples.merged(per_step)
    ordered = sorted(timeline.steps)
    for (_, _, prev_end), (s, next_start, _) in zip(ordered, ordered[1:], strict=False):
        if s in numbers:
            everything.values["step_gap"].append((next_start - prev_end) * 1e-9)
    overheads = Overheads(**everything.fields(Overheads()))
    overheads_by_step = [own.fields(overheads) for own in per_step]
    for fields_of_step in overheads_by_step:
        fields_of_step.pop("step_gap_s", None)

    def by_step_us(values: dict[int, float]) -> list[float | None]:
        return [None if i not in values else values[i] * 1e6 for i in range(len(steps))]

    tasks: dict[str, TaskCost] = {}
    for name, kind in kinds.items():
        if name not in work and name not in dispatch:
            continue
        tasks[name] = TaskCost(
            kind=kind,
            work_us=_quantiles([v * 1e6 for v in work[name]])
            if work.get(name)
            else [0.0] * len(QUANTILES),
            dispatch_us=_quantiles([v * 1e6 for v in dispatch[name]])
            if dispatch.get(name)
            else None,
            commands=_median_commands(commands.get(name, [])),
            launch_us=_median(launch[name]) * 1e6 if launch.get(name) else None,
            steps=max(len(work.get(name, [])), len(dispatch.get(name, []))),
            work_by_step_us=by_step_us(work_by_step.get(name, {})),
            dispatch_by_step_us=by_step_us(dispatch_by_step.get(name, {}))
            if dispatch.get(name)
            else [],
        )
    map_times = [
        c[2] for n, tc in tasks.items() if tc.kind in ("map", "unmap") for c in tc.commands
    ]
    sync_dispatch: dict[str, list[float]] = defaultdict(list)
    for tc in tasks.values():
        group = _sync_group(tc.kind)
        if group and tc.dispatch_us:
            sync_dispatch[group].append(tc.dispatch_us[_MEDIAN])
    link, note = fit_link([timeline], tasks=tasks)
    step_ms = [(e - s) * 1e-6 for _, s, e in steps]
    recorded = {
        "memory": meta.get("memory"),
        "cpu_workers": meta.get("cpu_workers"),
        "device": meta.get("device"),
        "scene": meta.get("scene"),
        "graph": timeline.graph,
        "steps_measured": len(steps),
        "skip_steps": skip_steps,
        "step_ms_median": float(np.median(step_ms)),
        "host_cores": host_cores,
        "device_host_threads": device_host_threads,
    }
    return FittedCosts(
        tasks=tasks,
        overheads=overheads,
        link=link,
        link_note=note,
        map_us=_median(map_times) if map_times else None,
        sync_dispatch_us={k: _median(v) for k, v in sync_dispatch.items()},
        recorded=recorded,
        step_numbers=[n for n, _, _ in steps],
        overheads_by_step=overheads_by_step,
    )


class _OverheadSamples:
    """Samples (s) of the scheduling overheads of one step, or of several."""

    def __init__(self) -> None:
        self.values: dict[str, list[float]] = defaultdict(list)
        self.post_wait: list[tuple[float, int]] = []  # (work after a wait, commands read)
        self.wake_after_wait: list[tuple[float, int]] = []  # (from a wait's end, commands)

    def add(self, key: str, work_s: float, count: int, length_ns: int) -> None:
        if key == "post_wait":
            self.post_wait.append((work_s, count))
        elif key == "worker_wake_after_wait":
            self.wake_after_wait.append((work_s, count))
        elif key == "launch_after_dispatch":
            self.values["launch"].append(length_ns * 1e-9)  # may be negative
        else:
            self.values[key].append(work_s)

    @classmethod
    def merged(cls, parts: list[_OverheadSamples]) -> _OverheadSamples:
        out = cls()
        for p in parts:
            for k, v in p.values.items():
                out.values[k].extend(v)
            out.post_wait.extend(p.post_wait)
            out.wake_after_wait.extend(p.wake_after_wait)
        return out

    def fields(self, fallback: Overheads) -> dict[str, float]:
        """``Overheads`` fields (s): the median of each one's samples, not below 0 (the
        launch offset excepted); a field with no sample takes ``fallback``'s value when
        another field depends on it, and is left out otherwise."""
        out: dict[str, float] = {}
        for f in fields(Overheads):
            key = f.name[:-2]
            if key in ("record_per_command", "worker_wake") or not self.values.get(key):
                continue
            m = _median(self.values[key])
            out[f.name] = m if key == "launch" else max(0.0, m)
        gap = out.get("control_gap_s", fallback.control_gap_s)
        per_command = [(w - gap) / n for w, n in self.post_wait if n > 0]
        if per_command:
            out["record_per_command_s"] = max(0.0, _median(per_command))
        per_command_s = out.get("record_per_command_s", fallback.record_per_command_s)
        # A worker released by a wait starts after the waited tasks' times were read.
        wake = list(self.values.get("worker_wake", []))
        wake += [w - per_command_s * n for w, n in self.wake_after_wait]
        if wake:
            out["worker_wake_s"] = max(0.0, _median(wake))
        return out


#: A CPU task that ended at most this long (ns) after another thread let go of the
#: interpreter lock is taken to have waited for it (the hand-over wakes a thread).
GIL_HANDOFF_NS = 15_000


def _gil_holds(
    evs: list[Event], start: int, end: int, control: int, workers: list[int]
) -> dict[int, list[tuple[int, int]]]:
    """Per thread lane, the intervals of ``[start, end)`` during which it held the
    interpreter lock: the control thread but while idle or waiting, a worker but while
    idle or in a task (its kernels are nogil)."""
    out = {}
    for lane in (control, *workers):
        free = sorted(
            (e.start_ns, e.end_ns)
            for e in evs
            if e.lane == lane
            and (e.kind in ("idle", "wait") or (lane != control and e.kind == "cpu"))
        )
        holds, t = [], start
        for s, e in free:
            if s > t:
                holds.append((t, s))
            t = max(t, e)
        if end > t:
            holds.append((t, end))
        out[lane] = holds
    return out


def _gil_delayed_from(span: Event, held: dict[int, list[tuple[int, int]]]) -> int | None:
    """When another thread held the lock until shortly before ``span`` (a CPU task)
    ended, the earliest time its kernel can have ended: the start of that hold (or the
    span's start); None when nothing suggests it waited."""
    end, lower = span.end_ns, None
    for lane, holds in held.items():
        if lane == span.lane:
            continue
        for a, b in holds:
            if a < end - 1_000 and b > end - GIL_HANDOFF_NS:
                candidate = max(span.start_ns, a)
                lower = candidate if lower is None else min(lower, candidate)
    return lower


#: Overhead samples that are device time, not a host thread's work.
_DEVICE_OVERHEADS = ("command_gap", "launch_after_dispatch")


def _step_overheads(
    evs: list[Event], start: int, end: int, control: int, queue: int, workers: list[int]
) -> list[tuple[str, int, int, int]]:
    """One step's scheduling overheads as ``(key, start_ns, end_ns, commands)``: the
    intervals a thread spent between its recorded spans running the scheduler (waking
    up, completing tasks, reading profiling times), and the device's gaps between
    commands. ``key`` names the :class:`~taskgraph.replay.Overheads` field it samples
    (``post_wait``: after a wait, with the number of commands it read)."""
    out: list[tuple[str, int, int, int]] = []
    cpu_end: dict[str, int] = {}
    dispatch_span: dict[str, tuple[int, int]] = {}
    device: dict[str, list[Event]] = defaultdict(list)
    for e in evs:
        if e.kind == "cpu":
            cpu_end[e.task] = max(cpu_end.get(e.task, 0), e.end_ns)
        elif e.kind == "dispatch" and e.lane == control:
            dispatch_span[e.task] = (e.start_ns, e.end_ns)
        elif e.lane == queue and e.kind in ("gpu_kernel", "copy", "map"):
            device[e.task].append(e)
    device_end = {t: max(e.end_ns for e in spans) for t, spans in device.items()}
    n_commands = {t: len(spans) for t, spans in device.items()}
    # the device queue: gaps between commands that were waiting in the queue
    previous: Event | None = None
    seen: set[str] = set()
    for e in sorted((e for s in device.values() for e in s), key=lambda e: e.start_ns):
        d = dispatch_span.get(e.task)
        if previous is not None:
            queued = e.task == previous.task or (d is not None and d[1] <= previous.end_ns)
            if queued and e.start_ns >= previous.end_ns:
                out.append(("command_gap", previous.end_ns, e.start_ns, 0))
        if e.task not in seen and d is not None:
            seen.add(e.task)
            if previous is None or previous.end_ns <= d[0]:
                out.append(("launch_after_dispatch", d[1], e.start_ns, 0))
        previous = e
    # the control thread
    lane = [e for e in evs if e.lane == control]
    wait_end: dict[str, int] = {}
    wait_commands: dict[str, int] = {}
    if lane and lane[0].kind == "dispatch":
        out.append(("control_start", start, lane[0].start_ns, 0))
    for i, e in enumerate(lane):
        nxt = lane[i + 1] if i + 1 < len(lane) else None
        if e.kind == "wait":
            covered = [t for t in e.detail.split(",") if t]
            count = sum(n_commands.get(t, 0) for t in covered)
            for t in covered:
                wait_end[t] = e.end_ns
                wait_commands[t] = count
            last = device_end.get(e.task)
            if last is not None and last > e.start_ns:
                out.append(("wait_blocked", last, e.end_ns, 0))
            else:
                out.append(("wait_done", e.start_ns, e.end_ns, 0))
            out.append(("post_wait", e.end_ns, nxt.start_ns if nxt is not None else end, count))
        elif e.kind == "dispatch" and nxt is not None:
            out.append(("control_gap", e.end_ns, nxt.start_ns, 0))
        elif e.kind == "idle" and nxt is not None and e.detail in cpu_end:
            out.append(("control_wake", cpu_end[e.detail], nxt.start_ns, 0))
    # the workers
    for w in workers:
        spans = [e for e in evs if e.lane == w]
        for e, nxt in zip(spans, spans[1:], strict=False):
            if e.kind == "cpu" and nxt.kind == "cpu":
                out.append(("worker_gap", e.end_ns, nxt.start_ns, 0))
            elif e.kind == "idle" and nxt.kind == "cpu":
                cause = e.detail
                if not cause:
                    if e.start_ns == start:
                        out.append(("worker_start", start, nxt.start_ns, 0))
                elif cause in cpu_end:
                    out.append(("worker_wake", cpu_end[cause], nxt.start_ns, 0))
                elif cause in wait_end:
                    out.append(
                        (
                            "worker_wake_after_wait",
                            wait_end[cause],
                            nxt.start_ns,
                            wait_commands[cause],
                        )
                    )
                elif cause in dispatch_span:
                    out.append(("worker_wake", dispatch_span[cause][1], nxt.start_ns, 0))
    return [(k, s, e, n) for k, s, e, n in out if e >= s or k == "launch_after_dispatch"]


def _median_commands(per_step: list[list[tuple[str, str, float]]]) -> list[list[Any]]:
    """Median device time (µs) of each command position, over the steps that had the
    most common number of commands."""
    if not per_step:
        return []
    count = Counter(len(c) for c in per_step).most_common(1)[0][0]
    same = [c for c in per_step if len(c) == count]
    out = []
    for i in range(count):
        label, kind, _ = same[0][i]
        out.append([label, kind, _median([c[i][2] for c in same]) * 1e6])
    return out


def fit_link(
    timelines: Iterable[Timeline],
    tasks: Mapping[str, TaskCost] | None = None,
    host_cores: int | None = None,
    device_host_threads: int = 0,
) -> tuple[Link | None, str]:
    """Bandwidth and latency of the copies in ``timelines``: least squares of each copy
    task's median device time against its bytes (one point per copy task and timeline).

    ``tasks`` gives the costs already fitted for a single timeline (otherwise each
    timeline is fitted with ``host_cores`` and ``device_host_threads``). Returns the link
    (None when there are no copies) and a note saying how it was fitted or why not.
    """
    points: list[tuple[int, float]] = []
    for tl in timelines:
        handles = tl.meta.get("graph", {}).get("handles", {})
        labels = {row[0]: row[2] for row in tl.meta.get("inserted", []) if row[1] in ("h2d", "d2h")}
        if not labels:
            continue
        costs = (
            tasks
            if tasks is not None
            else fit_costs(tl, host_cores=host_cores, device_host_threads=device_host_threads).tasks
        )
        for name, label in labels.items():
            tc = costs.get(name)
            if tc is None or not tc.commands:
                continue
            try:
                nbytes = label_bytes(label, handles)
            except Exception:  # no recorded size: the point cannot be used
                continue
            if nbytes > 0:
                points.append((nbytes, tc.median_us * 1e-6))
    if not points:
        return None, (
            "the timeline has no copies (a shared-mode or host run): no link was fitted; "
            "take it from a machine description"
        )
    x = np.array([p[0] for p in points], dtype=float)
    y = np.array([p[1] for p in points], dtype=float)
    how = f"least squares over {len(points)} copies of {int(x.min())}-{int(x.max())} bytes"
    if len(set(x.tolist())) >= 2:
        slope, intercept = np.polyfit(x, y, 1)
        if slope > 0 and intercept >= 0:
            residual = float(np.sqrt(np.mean((y - (slope * x + intercept)) ** 2)))
            link = Link(float(1.0 / slope / 1e9), float(intercept * 1e6))
            return link, f"{how}; rms residual {residual * 1e6:.1f} us"
    # one size only, or a negative latency: no latency, bandwidth through the origin
    slope = float(np.sum(x * y) / np.sum(x * x))
    if not math.isfinite(slope) or slope <= 0:
        return None, f"{how}: no positive bandwidth fits; take it from a machine description"
    return Link(float(1.0 / slope / 1e9), 0.0), f"{how}; latency not separable, set to 0"
