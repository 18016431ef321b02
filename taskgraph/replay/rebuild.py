"""Graphs rebuilt from a timeline's graph description (``run.structure``), with
placeholder functions that carry the bytes each inserted copy moves, and the memory plan
for another mode."""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from ..errors import GraphError
from ..graph import TaskGraph
from ..task import Affinity, HandleRef
from ..transfers import MemoryPlan, plan_copies, plan_maps, row_range
from .machine import MEMORY_MODES, SYNC_KINDS, recorded_memory


@dataclass(frozen=True)
class Placeholder:
    """Stands in for a task's function in a replayed graph; calling it raises.

    ``kind`` is ``task`` for an original task, or the memory plan's ``h2d``, ``d2h``,
    ``map``, ``unmap``; ``handle`` the handle (or part label) it moves or maps and
    ``nbytes`` how many bytes (-1: unknown).
    """

    kind: str = "task"
    handle: str = ""
    nbytes: int = -1

    def __call__(self, ctx: Any) -> Any:
        raise GraphError("a replayed graph's tasks are placeholders; they cannot run")


def handle_bytes(handles: Mapping[str, Any], base: str, lo: Fraction, hi: Fraction) -> int:
    """Bytes of rows ``[lo, hi)`` (fractions of the first axis) of handle ``base``, where
    ``handles[base]`` is ``[nbytes, rows]`` (``run.structure["handles"]``): the split
    the copy policy uses (``transfers.row_range``)."""
    if base not in handles:
        raise GraphError(f"handle {base!r} has no recorded size (run.structure['handles'])")
    nbytes, rows = (int(v) for v in handles[base])
    a, b = row_range(rows, lo, hi)
    return (b - a) * (nbytes // max(rows, 1))


_RANGE = re.compile(r"^(?P<base>[^\[\]]+)\[(?P<a>\d+):(?P<b>\d+)/(?P<n>\d+)\]$")


def label_bytes(label: str, handles: Mapping[str, Any]) -> int:
    """Bytes of a transfer's handle label: ``x``, a part ``x[i/n]`` or a range of parts
    ``x[a:b/n]`` (``transfers.interval_label``)."""
    m = _RANGE.match(label)
    if m:
        n = int(m["n"])
        return handle_bytes(handles, m["base"], Fraction(int(m["a"]), n), Fraction(int(m["b"]), n))
    ref = HandleRef.parse(label)
    return handle_bytes(handles, ref.base, ref.lo, ref.hi)


def graph_from_description(
    description: Mapping[str, Any], hints: Mapping[str, float] | None = None
) -> TaskGraph:
    """The original graph of a timeline's ``run.structure`` (tasks in add order, their
    affinity, reads, writes and explicit predecessors), with :class:`Placeholder`
    functions; ``hints`` gives cost hints in seconds (default 1e-4 each)."""
    try:
        tasks = description["tasks"]
    except (KeyError, TypeError):
        raise GraphError("graph description has no 'tasks' list (run.structure)") from None
    graph = TaskGraph(str(description.get("name", "graph")))
    for a, b in description.get("swaps", ()):
        graph.swap_after_step(a, b)
    hints = hints or {}
    for t in tasks:
        graph.add_task(
            t["name"],
            Placeholder(),
            t["affinity"],
            reads=t.get("reads", ()),
            writes=t.get("writes", ()),
            after=t.get("after", ()),
            cost_hint=float(hints.get(t["name"], 1e-4)),
        )
    return graph


def plan_replay(
    description: Mapping[str, Any], memory: str, hints: Mapping[str, float] | None = None
) -> MemoryPlan:
    """The graph of ``description`` (a timeline's ``run.structure``) as it runs under
    ``memory`` (a mechanism of :data:`MEMORY_MODES`, or an older timeline's name for one:
    :func:`recorded_memory`): planned by ``transfers.plan_maps`` or ``plan_copies`` exactly
    as the memory policies plan it (``svm`` and ``host`` insert nothing), each inserted task's
    :class:`Placeholder` carrying the bytes it maps or moves."""
    memory = recorded_memory(memory)
    if memory not in MEMORY_MODES:
        raise GraphError(f"memory mode must be one of {', '.join(MEMORY_MODES)}, got {memory!r}")
    graph = graph_from_description(description, hints)
    handles = description.get("handles") or {}
    initial = set(handles) if handles else graph.handles()
    if memory == "copy":

        def make_copy(kind: str, base: str, lo: Fraction, hi: Fraction) -> Placeholder:
            return Placeholder(kind, base, handle_bytes(handles, base, lo, hi) if handles else -1)

        plan = plan_copies(graph, initial, make_copy)
    elif memory == "mapped":

        def size(base: str) -> int:
            return int(handles[base][0]) if base in handles else -1

        plan = plan_maps(
            graph,
            initial,
            lambda base, writable: Placeholder("map", base, size(base)),
            lambda base: Placeholder("unmap", base, size(base)),
        )
    else:
        plan = MemoryPlan(graph, [], initial)
    plan.graph.validate(initial=plan.initial)
    return plan


def task_kind(graph: TaskGraph, name: str) -> str:
    """The kind (:data:`TASK_KINDS`) of task ``name``: ``cpu`` for a CPU task; for a GPU
    task its placeholder's or its name's sync kind (``map:x`` -> ``map``), else
    ``kernel``."""
    task = graph[name]
    if task.affinity is Affinity.CPU:
        return "cpu"
    fn = task.fn
    if isinstance(fn, Placeholder) and fn.kind in SYNC_KINDS:
        return fn.kind
    if task.meta.get("sync"):
        prefix = name.split(":", 1)[0]
        if prefix in SYNC_KINDS:
            return prefix
    return "kernel"
