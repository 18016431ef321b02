"""Fitted task costs: :class:`TaskCost` per task, :class:`FittedCosts` per recording (the
``taskgraph.replay.CostModel`` a replay draws from), and their JSON file (µs)."""

from __future__ import annotations

import json
import random
import re
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from taskgraph.replay import KernelWaits, Link, Overheads, label_bytes

FORMAT = "hetsim-costmodel"
VERSION = 1

#: Percentiles kept of each task's work and dispatch time per step (finer in the tail, so
#: that a rare preemption is drawn as rarely as it happened).
QUANTILES = (0, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 95, 98, 100)
_MEDIAN = QUANTILES.index(50)
_P10, _P90 = QUANTILES.index(10), QUANTILES.index(90)

#: How a replay varies costs from step to step (:attr:`FittedCosts.variability`).
VARIABILITIES = ("median", "sample", "steps")

#: For a GPU task the recording did not have, by kind: the groups of
#: :attr:`FittedCosts.sync_dispatch_us` its dispatch time is taken from, first present
#: first. A copy or a map enqueues one command on a host pointer, as the other does; a
#: kernel launch (one command or a few) is the last resort, never zero: on the 2-core
#: development machine a copy's dispatch took 0.54-1.10x (median 0.78x) the median kernel
#: dispatch in five copy-mode runs of the replay scene.
DISPATCH_FALLBACK = {
    "map": ("map", "copy", "unmap", "kernel"),
    "unmap": ("unmap", "map", "copy", "kernel"),
    "h2d": ("copy", "map", "unmap", "kernel"),
    "d2h": ("copy", "map", "unmap", "kernel"),
}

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

    def rescaled(self, factor: float, fixed_us: float = 0.0, new_fixed_us: float = 0.0) -> TaskCost:
        """The same task with its work above a fixed part ``fixed_us`` times ``factor``
        and the fixed part replaced by ``new_fixed_us``: ``new_fixed + (w - fixed) *
        factor`` for each figure ``w`` (µs); with the defaults, every figure times
        ``factor``. A figure below a positive ``fixed_us`` is all fixed part, scaled by
        ``new_fixed / fixed``. Its commands scale by ``factor``."""

        def f(v: float) -> float:
            if v > fixed_us or fixed_us == 0:
                return new_fixed_us + (v - fixed_us) * factor
            return v * new_fixed_us / fixed_us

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
        overheads: the fitted ``taskgraph.replay.Overheads`` (seconds); a wake-up
            latency's figure leaves out the wake-ups that waited for a kernel's end.
        kernel_waits: the fraction of wake-ups landing in a host-occupying kernel that
            waited for its end, by wake kind (``taskgraph.replay.KernelWaits``).
        kernel_wake_ups: the counts it comes from: per wake kind, ``waited`` (started at
            a kernel's end) and ``shared`` (started while the kernel ran).
        link: the fitted link, or None when the timeline had no copies.
        link_note: how the link was fitted, or why there is none.
        map_us: median device time of a map or unmap command (µs), for map tasks the
            recording did not have; None when it had none.
        sync_dispatch_us: median dispatch time (µs) of the recording's tasks by group
            (``map``, ``unmap``, ``copy``, ``kernel``), for inserted tasks it did not have:
            a copy it did not have costs what its copies cost, else what its maps cost
            (both enqueue a command on a host pointer; an unmap only releases one), else
            what its kernels' dispatches cost (:data:`DISPATCH_FALLBACK`).
        recorded: what the timeline was (memory mode, workers, device, scene, steps, its
            median step in ms, the host sharing assumed in the fit).
        variability: how the cost of a task varies from step to step (draws are
            reproducible from ``seed``): ``median`` (never: its median), ``sample``
            (drawn from its recorded quantiles, independently of the other tasks), or
            ``steps`` (each replayed step takes every task's cost, and the overheads,
            from one recorded step drawn at random: a step slowed down as a whole, by a
            busy machine, stays so).
        cpu_slowdown: a CPU task's slowdown by what ran beside it
            (:func:`~profiles.costmodel.cpu_slowdown`; empty: processor sharing), which
            the replay applies (``taskgraph.replay.SimClock``) on a machine with the
            recording's host cores and device host threads (:attr:`slowdown_fitted_on`).
        step_numbers: the measured steps of the recording, in order.
        overheads_by_step: per measured step, the overheads fitted from that step alone
            (field name -> s; fields with no sample in the step are left out).
    """

    tasks: dict[str, TaskCost]
    overheads: Overheads = field(default_factory=Overheads)
    kernel_waits: KernelWaits = field(default_factory=KernelWaits)
    kernel_wake_ups: dict[str, dict[str, int]] = field(default_factory=dict)
    link: Link | None = None
    link_note: str = ""
    map_us: float | None = None
    sync_dispatch_us: dict[str, float] = field(default_factory=dict)
    cpu_slowdown: dict[str, float] = field(default_factory=dict)
    recorded: dict[str, Any] = field(default_factory=dict)
    variability: str = "median"
    seed: int = 0
    step_numbers: list[int] = field(default_factory=list)
    overheads_by_step: list[dict[str, float]] = field(default_factory=list)

    # -- taskgraph.replay.CostModel --------------------------------------------------------
    @property
    def slowdown_fitted_on(self) -> tuple[int | None, int] | None:
        """The host cores and device host threads of the recording :attr:`cpu_slowdown` was
        fitted on (``recorded``), where the replay may use it
        (``taskgraph.replay.slowdown_for``); None for a model saved without them."""
        if "host_cores" not in self.recorded:
            return None
        return self.recorded["host_cores"], int(self.recorded.get("device_host_threads") or 0)

    def slowdown_note(self, used: Mapping[str, float], machine: Any) -> str:
        """How a replay on ``machine`` ran the CPU tasks, given the curve it ``used``
        (``ReplayExecutor.cpu_slowdown``): under this model's slowdown curve, or sharing
        the cores, and why."""
        if used:
            return "the recording's slowdown curve"
        if not self.cpu_slowdown:
            return "processor sharing (the cost model has no slowdown curve)"
        cores, threads = self.slowdown_fitted_on or (None, 0)
        return (
            f"processor sharing: the slowdown curve was fitted on {cores} host cores with "
            f"{threads} device host threads, {machine.name} has {machine.host_cores} and "
            f"{machine.device_host_threads}"
        )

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
        group = self._dispatch_group(kind)
        return None if group is None else self.sync_dispatch_us[group] * 1e-6

    def _dispatch_group(self, kind: str) -> str | None:
        """The :attr:`sync_dispatch_us` group a task of ``kind`` the recording did not have
        takes its dispatch time from: its own group, else the nearest the recording had
        (:data:`DISPATCH_FALLBACK`)."""
        for key in DISPATCH_FALLBACK.get(kind, ("kernel",)):
            if key in self.sync_dispatch_us:
                return key
        return None

    def dispatch_term(self, task: str, kind: str) -> str:
        """Which cost term gives ``task``'s dispatch time, in words (for a predicted
        timeline's ``run.replay["cost_terms"]``)."""
        tc = self.tasks.get(task)
        if tc is not None and tc.dispatch_us:
            return "its recorded dispatch"
        group = self._dispatch_group(kind)
        if group is None:
            return "none: 0"
        own = _sync_group(kind)
        how = "" if group == own else f" (the recording had no {own or kind} dispatch)"
        return (
            f"the recording's median {group} dispatch, {self.sync_dispatch_us[group]:.1f} us{how}"
        )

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
        recorded_structure: Mapping[str, Any],
        description: Mapping[str, Any],
        bandwidth_gb_s: float,
        fixed_us: float | None = None,
    ) -> tuple[FittedCosts, dict[str, float]]:
        """Costs for the graph ``description`` whose task families (``family[i]``, ``i`` =
        0..n-1) have other sizes than the ``recorded_structure`` graph's: a graph built for
        another worker count (both are ``run.structure`` descriptions, handle sizes
        included).

        A family is a CPU family when its recorded parts are CPU tasks (their kind, not
        the graph's affinity string: an ``any`` part that ran on a worker is one). Each
        CPU part of a family costs a fixed ``f`` (calling the task: ``fixed_us``, by
        default the median of the recording's cheapest CPU task, which bounds it), plus
        the bytes it touches (:func:`family_part_bytes`, in its own graph) over
        ``bandwidth_gb_s``, plus a share ``C / n`` of the family's compute ``C``, which
        stays the same however the family is split. ``C`` is fitted so that the recorded
        parts are reproduced: a recorded part of cost ``c`` (µs, each quantile and step)
        with fixed part ``f + b1 / bw`` gives ``C = n1 * (c - f - b1 / bw)``, so a rebuilt
        part costs ``f + b2 / bw + (c - f - b1 / bw) * n1 / n2``. A recorded figure below
        its fixed part is all fixed part, scaled by the fixed parts' ratio. Bytes that
        split with the parts act as compute; bytes each part touches whole (a part that
        zeroes a buffer of its own, a merge slice that reads every group's rows) grow
        the family's total with ``n``. A CPU family the recording has no part of (the
        merge of a 1-worker recording) costs ``f + b2 / bw`` a part (``C = 0``), listed
        in the second value returned (task -> µs), when all its parts have affinity
        ``cpu``; one with a ``gpu`` or ``any`` part, which may run on the device, gets no
        cost here. GPU families are rescaled by ``n1 / n2``, every figure. Tasks outside
        families keep their costs.

        Raises:
            ValueError: ``bandwidth_gb_s`` not positive, or a recorded CPU part that
                ``recorded_structure`` lacks (a cost model fitted to another graph).
        """
        if bandwidth_gb_s <= 0:
            raise ValueError(f"bandwidth_gb_s must be positive, got {bandwidth_gb_s!r}")
        if fixed_us is None:
            cpu = [tc.median_us for tc in self.tasks.values() if tc.kind == "cpu"]
            fixed_us = min(cpu) if cpu else 0.0
        us_per_byte = 1.0 / (bandwidth_gb_s * 1e3)
        old_bytes = family_part_bytes(recorded_structure)
        new_bytes = family_part_bytes(description)
        wanted: dict[str, list[str]] = defaultdict(list)
        affinity: dict[str, str | None] = {}
        for t in description.get("tasks", []):
            m = _PART_TASK.match(t["name"])
            if m:
                wanted[m["family"]].append(t["name"])
                affinity[t["name"]] = t.get("affinity")
        have: dict[str, list[str]] = defaultdict(list)
        for n in self.tasks:
            m = _PART_TASK.match(n)
            if m:
                have[m["family"]].append(n)
        tasks = dict(self.tasks)
        estimates: dict[str, float] = {}
        for fam, new in wanted.items():
            old = have.get(fam)
            if not old:
                if not all(affinity[n] == "cpu" for n in new):
                    continue
                for n in new:
                    us = fixed_us + new_bytes[n] * us_per_byte
                    estimates[n] = us
                    tasks[n] = TaskCost(kind="cpu", work_us=[us] * len(QUANTILES), steps=0)
                continue
            if len(old) == len(new):
                continue
            n1, n2 = len(old), len(new)
            mean = _mean_cost([self.tasks[o] for o in old])
            for o in old:
                tasks.pop(o, None)
            if mean.kind != "cpu":
                for n in new:
                    tasks[n] = mean.rescaled(n1 / n2)
                continue
            missing = [o for o in old if o not in old_bytes]
            if missing:
                raise ValueError(
                    f"the cost model's CPU task {missing[0]!r} is not a task of the recorded "
                    "structure: the costs were fitted to another graph"
                )
            f = min(fixed_us, mean.median_us)
            b1 = float(np.mean([old_bytes[o] for o in old]))
            for n in new:
                tasks[n] = mean.rescaled(
                    n1 / n2, f + b1 * us_per_byte, f + new_bytes[n] * us_per_byte
                )
        return replace(self, tasks=tasks), estimates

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
            "kernel_waits": asdict(self.kernel_waits),
            "kernel_wake_ups": self.kernel_wake_ups,
            "link": None
            if self.link is None
            else {"bandwidth_gb_s": self.link.bandwidth_gb_s, "latency_us": self.link.latency_us},
            "link_note": self.link_note,
            "map_us": self.map_us,
            "sync_dispatch_us": self.sync_dispatch_us,
            "cpu_slowdown": self.cpu_slowdown,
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
            kernel_waits=KernelWaits(**data.get("kernel_waits", {})),
            kernel_wake_ups={k: dict(v) for k, v in data.get("kernel_wake_ups", {}).items()},
            link=None if link is None else Link(link["bandwidth_gb_s"], link["latency_us"]),
            link_note=data.get("link_note", ""),
            map_us=data.get("map_us"),
            sync_dispatch_us=dict(data.get("sync_dispatch_us", {})),
            cpu_slowdown={k: float(v) for k, v in data.get("cpu_slowdown", {}).items()},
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
            "kernel_waits": asdict(self.kernel_waits),
            "tasks": len(self.tasks),
        }


def family_part_bytes(description: Mapping[str, Any]) -> dict[str, float]:
    """The bytes each task of a split family (``family[i]``) of the graph
    ``description`` (a ``run.structure``, handle sizes included) touches per call,
    whatever its affinity (where it ran is its recorded kind): a part label (``x[i/n]``)
    its own bytes, a whole handle read or written ``1/n`` of its bytes for a family of
    ``n`` parts (the parts split its rows; a 1-part family touches its whole handles
    whole)."""
    rows = description.get("tasks", [])
    handles = description.get("handles", {})
    parts: dict[str, int] = defaultdict(int)
    for t in rows:
        m = _PART_TASK.match(t["name"])
        if m:
            parts[m["family"]] += 1
    out: dict[str, float] = {}
    for t in rows:
        m = _PART_TASK.match(t["name"])
        if not m:
            continue
        n = parts[m["family"]]
        out[t["name"]] = sum(
            label_bytes(label, handles) / (1 if "[" in label else n)
            for label in [*t.get("reads", []), *t.get("writes", [])]
        )
    return out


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
def quantiles_of(values: list[float]) -> list[float]:
    """The :data:`QUANTILES` percentiles of ``values``: a ``TaskCost``'s spread."""
    return [float(v) for v in np.percentile(np.asarray(values, dtype=float), QUANTILES)]


def _median(values: list[float], default: float = 0.0) -> float:
    return float(np.median(values)) if values else default
