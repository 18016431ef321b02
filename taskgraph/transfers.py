"""Memory plans: the map, unmap and copy tasks a memory policy adds to a graph.

A graph's tasks say which handles they read and write; they do not say where the bytes
live. A memory policy turns the graph into the graph that runs by inserting
synchronisation tasks, all run by the GPU control thread:

* mapped (``MappedPolicy``, one allocation seen by both sides, or a copy per map on a
  discrete GPU): before a CPU task touches a handle the device may use,
  ``map:<handle>``; before a GPU task uses a handle that is
  mapped in a way it may not (written by the host, or about to be written by the device),
  ``unmap:<handle>``. Maps cover whole handles.
* copy (``CopyPolicy``, a device buffer and a host array): each handle has a host side
  and a device side, and the policy tracks which is valid, part by part. A GPU task that
  uses a part whose device side is stale gets ``h2d:<part>`` before it; a CPU task gets
  ``d2h:<part>``. A write makes the writer's side the only valid one.

Writes count as uses: a task that writes part of a handle needs that part valid on its
side first, since it may leave some of it unchanged.

A step graph runs again and again, so a plan is computed for the steady state: the walk
over the tasks (in the order they were added), then the graph's swaps
(``TaskGraph.swap_after_step``), is repeated, starting from where the previous walk
ended, until the state at the end of a step equals the state at its start.
Running the steady-state plan from a more valid state (the first step) only copies
bytes that were already right.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

from .graph import TaskGraph
from .task import HandleRef, Task

HOST, DEVICE = "host", "device"
SIDE_SEP = "@"


@dataclass(frozen=True)
class SyncTask:
    """One inserted task: ``kind`` is ``h2d``, ``d2h``, ``map`` or ``unmap``; ``handle`` the
    handle or part it moves; ``before`` the task that needs it."""

    name: str
    kind: str
    handle: str
    before: str


@dataclass
class MemoryPlan:
    """The graph that runs under a policy, and what was added to it.

    Attributes:
        graph: the original tasks plus the inserted ones, in an order with the same
            meaning as the original's.
        inserted: every inserted task, in graph order.
        initial: handle names that hold a value before the first step.
        end_state: the policy's per-handle state at the end of every step (steady state).
    """

    graph: TaskGraph
    inserted: list[SyncTask]
    initial: set[str]
    end_state: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> str:
        """One line per inserted task: ``kind handle  before  task``."""
        return "\n".join(f"{s.kind:<6} {s.handle:<24} before {s.before}" for s in self.inserted)


# -- intervals of a handle ------------------------------------------------------------
class Segments:
    """A piecewise-constant value over ``[0, 1)``, the fraction of a handle's first axis."""

    def __init__(self, value: Any):
        self.cuts = [Fraction(0), Fraction(1)]
        self.values = [value]

    def _split(self, x: Fraction) -> None:
        if x in self.cuts:
            return
        for i in range(len(self.values)):
            if self.cuts[i] < x < self.cuts[i + 1]:
                self.cuts.insert(i + 1, x)
                self.values.insert(i + 1, self.values[i])
                return

    def pieces(self, lo: Fraction, hi: Fraction) -> list[tuple[Fraction, Fraction, Any]]:
        out = []
        for i, v in enumerate(self.values):
            a, b = max(self.cuts[i], lo), min(self.cuts[i + 1], hi)
            if a < b:
                out.append((a, b, v))
        return out

    def update(self, lo: Fraction, hi: Fraction, fn: Callable[[Any], Any]) -> None:
        self._split(lo)
        self._split(hi)
        for i in range(len(self.values)):
            if lo <= self.cuts[i] and self.cuts[i + 1] <= hi:
                self.values[i] = fn(self.values[i])
        self._merge()

    def _merge(self) -> None:
        cuts: list[Fraction] = [self.cuts[0]]
        values: list[Any] = []
        for i, v in enumerate(self.values):
            if values and values[-1] == v:
                cuts[-1] = self.cuts[i + 1]
            else:
                values.append(v)
                cuts.append(self.cuts[i + 1])
        self.cuts, self.values = cuts, values

    def key(self) -> tuple:
        return tuple(self.cuts), tuple(self.values)


def interval_parts(base: str, lo: Fraction, hi: Fraction) -> list[str]:
    """Names of equal parts of ``base`` that exactly cover ``[lo, hi)``."""
    if lo == 0 and hi == 1:
        return [base]
    d = math.lcm(lo.denominator, hi.denominator)
    return [f"{base}[{i}/{d}]" for i in range(int(lo * d), int(hi * d))]


def interval_label(base: str, lo: Fraction, hi: Fraction) -> str:
    parts = interval_parts(base, lo, hi)
    if len(parts) == 1:
        return parts[0]
    d = math.lcm(lo.denominator, hi.denominator)
    return f"{base}[{int(lo * d)}:{int(hi * d)}/{d}]"


def row_range(length: int, lo: Fraction, hi: Fraction) -> tuple[int, int]:
    """Rows ``[a, b)`` of an axis of ``length`` for the fraction interval ``[lo, hi)``
    (the split ``taskgraph.part_range`` uses)."""
    return (length * lo.numerator) // lo.denominator, (length * hi.numerator) // hi.denominator


def gpu_only_handles(graph: TaskGraph) -> set[str]:
    """Handles that GPU tasks use and no CPU task does, counting a swapped pair as one
    (``TaskGraph.swap_after_step``): what ``DataStore.attach(device_only=...)`` may place
    on the device alone, so that no mode maps, pins or copies them."""
    gpu: set[str] = set()
    cpu: set[str] = set()
    for task in graph:
        used = {ref.base for ref, _ in _refs(task)}
        (gpu if task.affinity.value == "gpu" else cpu).update(used)
    for a, b in graph.swaps:
        if a in cpu or b in cpu:
            cpu |= {a, b}
    return gpu - cpu


# -- the planner ----------------------------------------------------------------------
def apply_swaps(state: dict, swaps) -> dict:
    """Exchange the per-handle states of each swapped pair, as the executor exchanges the
    storage between steps (``TaskGraph.swap_after_step``); returns ``state``."""
    for a, b in swaps:
        state[a], state[b] = state[b], state[a]
    return state


class _Builder:
    """Accumulates the planned graph: the original tasks renamed, plus sync tasks."""

    def __init__(self, graph: TaskGraph):
        self.graph = TaskGraph(graph.name)
        self.graph.swaps = list(graph.swaps)
        self.inserted: list[SyncTask] = []
        self.used: set[str] = set(graph.names)

    def unique(self, name: str) -> str:
        candidate, k = name, 2
        while candidate in self.used:
            candidate, k = f"{name}#{k}", k + 1
        self.used.add(candidate)
        return candidate

    def sync(self, kind: str, label: str, before: str, fn, reads, writes) -> str:
        name = self.unique(f"{kind}:{label}")
        self.graph.add_task(
            name,
            fn,
            "gpu",
            reads=reads,
            writes=writes,
            cost_hint=2e-5,
            sync=True,
        )
        self.inserted.append(SyncTask(name, kind, label, before))
        return name


def steady_state(walk: Callable[[dict, _Builder | None], dict], start: dict) -> dict:
    """Repeat ``walk`` (state in, state out) until a step ends where it started."""
    state = start
    for _ in range(8):
        # A walk updates the segments it is given in place: walk a copy, so that the
        # start state survives to be compared with the end.
        end = walk(_copy_state(state), None)
        if _key(end) == _key(state):
            return state
        state = end
    raise RuntimeError("memory plan did not reach a steady state in 8 steps")


def _key(state: dict) -> tuple:
    return tuple(sorted((k, v.key() if isinstance(v, Segments) else v) for k, v in state.items()))


def _copy_state(state: dict) -> dict:
    out = {}
    for k, v in state.items():
        if isinstance(v, Segments):
            s = Segments(None)
            s.cuts, s.values = list(v.cuts), list(v.values)
            out[k] = s
        else:
            out[k] = v
    return out


def _refs(task: Task) -> list[tuple[HandleRef, bool]]:
    """Every handle the task uses, with whether it writes it."""
    return [(r, False) for r in task.read_refs] + [(w, True) for w in task.write_refs]


# -- copy mode ---------------------------------------------------------------------------
def side_name(name: str, side: str) -> str:
    """``force[0/2]`` on the host side is ``force@host[0/2]``."""
    ref = HandleRef.parse(name)
    qualified = f"{ref.base}{SIDE_SEP}{side}"
    return name.replace(ref.base, qualified, 1)


def plan_copies(graph: TaskGraph, initial: set[str], make_copy) -> MemoryPlan:
    """The copy-mode plan (see the module docstring).

    ``make_copy(kind, base, lo, hi)`` returns the function of a transfer task.
    """
    bases = graph.handles() | set(initial)
    start = {b: Segments((True, True)) for b in bases}  # after upload both sides agree

    def walk(state: dict, out: _Builder | None) -> dict:
        for task in graph:
            side = DEVICE if task.affinity.value == "gpu" else HOST
            need = 1 if side == DEVICE else 0
            for ref, writes in _refs(task):
                seg = state[ref.base]
                for lo, hi, valid in seg.pieces(ref.lo, ref.hi):
                    if not valid[need] and out is not None:
                        kind = "h2d" if side == DEVICE else "d2h"
                        src, dst = (HOST, DEVICE) if side == DEVICE else (DEVICE, HOST)
                        parts = interval_parts(ref.base, lo, hi)
                        out.sync(
                            kind,
                            interval_label(ref.base, lo, hi),
                            task.name,
                            make_copy(kind, ref.base, lo, hi),
                            reads=[side_name(p, src) for p in parts],
                            writes=[side_name(p, dst) for p in parts],
                        )
                seg.update(
                    ref.lo, ref.hi, lambda v, n=need: (True, v[1]) if n == 0 else (v[0], True)
                )
                if writes:
                    seg.update(ref.lo, ref.hi, lambda v, n=need: (n == 0, n == 1))
            if out is not None:
                out.graph.add_task(
                    task.name,
                    task.fn,
                    task.affinity,
                    reads=[side_name(r, side) for r in task.reads],
                    writes=[side_name(w, side) for w in task.writes],
                    after=task.after,
                    cost_hint=task.cost_hint,
                    **task.meta,
                )
        return apply_swaps(state, graph.swaps)

    state = steady_state(walk, start)
    builder = _Builder(graph)
    end = walk(_copy_state(state), builder)
    sides = {side_name(b, s) for b in initial for s in (HOST, DEVICE)}
    return MemoryPlan(builder.graph, builder.inserted, sides, end)


# -- mapped mode -------------------------------------------------------------------------
UNMAPPED, MAPPED_READ, MAPPED_WRITE = "unmapped", "mapped-read", "mapped-write"


def plan_maps(graph: TaskGraph, initial: set[str], make_map, make_unmap) -> MemoryPlan:
    """The mapped-mode plan (see the module docstring).

    ``make_map(base, writable)`` and ``make_unmap(base)`` return the tasks' functions.
    """
    bases = graph.handles() | set(initial)
    start = dict.fromkeys(bases, UNMAPPED)

    def walk(state: dict, out: _Builder | None) -> dict:
        for task in graph:
            cpu = task.affinity.value == "cpu"
            after = list(task.after)
            wanted: dict[str, bool] = {}  # base -> written by the task
            for ref, writes in _refs(task):
                wanted[ref.base] = wanted.get(ref.base, False) or writes
            for base, writes in wanted.items():
                now = state[base]
                if cpu:
                    ok = now == MAPPED_WRITE or (now == MAPPED_READ and not writes)
                    if ok:
                        continue
                    if now != UNMAPPED and out is not None:
                        out.sync("unmap", base, task.name, make_unmap(base), (), [base])
                    if out is not None:
                        name = out.sync(
                            "map",
                            base,
                            task.name,
                            make_map(base, writes),
                            [base],
                            [base] if writes else [],
                        )
                        after.append(name)  # the CPU task waits for the map to complete
                    state[base] = MAPPED_WRITE if writes else MAPPED_READ
                else:
                    ok = now == UNMAPPED or (now == MAPPED_READ and not writes)
                    if ok:
                        continue
                    if out is not None:
                        out.sync("unmap", base, task.name, make_unmap(base), (), [base])
                    state[base] = UNMAPPED
            if out is not None:
                out.graph.add_task(
                    task.name,
                    task.fn,
                    task.affinity,
                    reads=task.reads,
                    writes=task.writes,
                    after=after,
                    cost_hint=task.cost_hint,
                    **task.meta,
                )
        return apply_swaps(state, graph.swaps)

    state = steady_state(walk, start)
    builder = _Builder(graph)
    end = walk(dict(state), builder)
    return MemoryPlan(builder.graph, builder.inserted, set(initial), end)


def inserted_rows(inserted: Iterable[SyncTask]) -> list[list[str]]:
    """A memory plan's inserted tasks as the rows ``[name, kind, handle, before]`` of a
    timeline's ``inserted`` list (``run.inserted`` once loaded)."""
    return [[s.name, s.kind, s.handle, s.before] for s in inserted]
