"""Placement: which side runs each task of affinity ``any``, chosen by predicted finish.

A task with one implementation per side (``Task(..., affinity="any", impls={"gpu": ...,
"cpu": ...})``) runs where a :class:`Placement` puts it. A placement is a frozen value
(task name -> ``gpu`` or ``cpu``), written to and read from JSON, and applied to a graph
before it runs (:meth:`Placement.apply` pins every ``any`` task to its side, with that
side's implementation); the memory policy then plans the transfers of the pinned graph,
as for any graph.

Choosing one, as StarPU's ``dmda`` does, from measured costs:

1. *Calibrate* (:func:`calibrate`): run the graph pinned by the start placement and by
   its flip (every ``any`` task on the other side), :data:`CALIBRATION_STEPS` steps each,
   recording every task's compute, dispatch and device time per side
   (:class:`SideCosts`). Each ``any`` task is then measured on both sides. The caller runs
   the steps on scratch data, so the calibration does not touch the run's results. A
   task's cost is the median of its steps once the steps beyond ``OUTLIER_MADS``
   median absolute deviations of the median are dropped (``taskgraph.samples``): a step another
   process slowed down does not move it.
2. *Predict* (:func:`predict_step`): replay one placement's step on a machine with the
   measured costs (``taskgraph.replay``): the control thread's dispatches, the device
   queue, the workers, the host cores they share, and the transfers the memory mode
   inserts for that placement (none in the zero-copy modes; copies of the bytes each
   crossing handle holds over the link in copy mode).
3. *Search* (:func:`choose`): the start placement, each side for every task, the greedy
   earliest-finish-time placement (:func:`heft`), then local search from the best of them,
   flipping one task at a time while the replayed step gets shorter. The best is chosen
   only when predicted :data:`MARGIN` faster than the start and, given the predictions
   under each draw of calibration samples (``confirm``), by more than their spread; else
   the start is kept.

The search depends on the measured costs, so it is done once, before the run; the run
itself only applies the frozen placement, so its results do not depend on timing, and
running again with the same placement repeats it bit for bit.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import GraphError
from .graph import TaskGraph
from .observer import Observer, SpanKind
from .replay import FixedCosts, Link, Machine, ReplayExecutor, plan_replay
from .replay.costs import Command, CostModel, Overheads
from .replay.rebuild import handle_bytes
from .samples import prediction_spread, robust_cost
from .scheduler import describe_graph
from .task import SIDES, Affinity

#: Steps each calibration placement runs. The first is warm-up (numba compiles, kernels
#: are built and bound, buffers first mapped) and dropped; the other 24 give each task 24
#: samples per side (StarPU asks 10 per task and processor). Fewer let the choice move
#: with the machine's load; more no longer steadied it (the measured spreads of the
#: predicted step by sample count: docs/simulation.md, "Placement").
CALIBRATION_STEPS = 25
#: How much faster (a fraction of its step) a placement must be predicted than the start
#: placement to replace it: below this the difference is within the replay's error.
MARGIN = 0.02
#: Replayed steps per prediction; the first (priorities from cost hints) is dropped.
PREDICT_STEPS = 4
PLACEMENT_FORMAT = 1
_SIDE_NAMES = tuple(s.value for s in SIDES)


@dataclass(frozen=True)
class Placement:
    """The side of each ``any`` task: ``sides`` is ``((task, "gpu" | "cpu"), ...)``
    sorted by task name. Build one with :meth:`of`; hashable and comparable."""

    sides: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        seen: dict[str, str] = {}
        for item in self.sides:
            try:
                name, side = item
            except (TypeError, ValueError):
                raise GraphError(f"placement: expected (task, side) pairs, got {item!r}") from None
            if not isinstance(name, str) or not name:
                raise GraphError(f"placement: task names are non-empty strings, got {name!r}")
            side = str(side.value if isinstance(side, Affinity) else side).lower()
            if side not in _SIDE_NAMES:
                raise GraphError(
                    f"placement: task {name!r} has side {side!r} (expected gpu or cpu)"
                )
            if name in seen:
                raise GraphError(f"placement: task {name!r} is placed twice")
            seen[name] = side
        object.__setattr__(self, "sides", tuple(sorted(seen.items())))

    @classmethod
    def of(cls, sides: Mapping[str, str | Affinity]) -> Placement:
        """A placement from ``{task: side}``."""
        if not isinstance(sides, Mapping):
            raise GraphError(f"placement: expected a table task -> side, got {sides!r}")
        return cls(tuple((str(k), v) for k, v in sides.items()))

    @classmethod
    def uniform(cls, graph: TaskGraph, side: str | Affinity) -> Placement:
        """Every ``any`` task of ``graph`` on ``side``."""
        return cls.of({name: side for name in graph.unplaced()})

    def as_dict(self) -> dict[str, str]:
        return dict(self.sides)

    def side(self, task: str) -> str:
        for name, side in self.sides:
            if name == task:
                return side
        raise GraphError(f"placement has no side for task {task!r}")

    def with_side(self, task: str, side: str) -> Placement:
        """The same placement with ``task`` on ``side``."""
        return Placement.of({**self.as_dict(), task: side})

    def flipped(self) -> Placement:
        """Every task on the other side."""
        return Placement.of({n: "cpu" if s == "gpu" else "gpu" for n, s in self.sides})

    def label(self) -> str:
        """One line: ``task=side`` for each task, by name."""
        return " ".join(f"{n}={s}" for n, s in self.sides) or "(no any tasks)"

    def differences(self, other: Placement) -> list[str]:
        """The tasks placed differently in ``other``."""
        mine = self.as_dict()
        return [n for n, s in other.sides if mine.get(n) != s]

    # -- graphs ------------------------------------------------------------------------
    def check(self, graph: TaskGraph) -> None:
        """Raise :class:`GraphError` unless this places exactly the ``any`` tasks of
        ``graph``, naming the first task missing or not placeable."""
        free = graph.unplaced()
        mine = self.as_dict()
        for name in free:
            if name not in mine:
                raise GraphError(
                    f"placement gives no side for task {name!r} of graph {graph.name!r}"
                )
        for name in mine:
            if name not in graph:
                raise GraphError(f"placement names task {name!r}, which graph {graph.name!r} lacks")
            if name not in free:
                raise GraphError(
                    f"placement names task {name!r} of graph {graph.name!r}, which is pinned to "
                    f"{Affinity(graph[name].affinity).value!r} (only 'any' tasks are placed)"
                )

    def apply(self, graph: TaskGraph) -> TaskGraph:
        """``graph`` with every ``any`` task pinned to its side (that side's
        implementation); the other tasks, the order and the swaps as they are."""
        self.check(graph)
        mine = self.as_dict()
        out = TaskGraph(graph.name)
        for task in graph:
            out.add(task.pinned(mine[task.name]) if task.name in mine else task)
        for a, b in graph.swaps:
            out.swap_after_step(a, b)
        return out

    # -- files -------------------------------------------------------------------------
    def to_json(self, **facts: Any) -> dict[str, Any]:
        """``{"format": 1, "placement": {task: side}, **facts}`` (facts: how it was chosen)."""
        return {"format": PLACEMENT_FORMAT, "placement": self.as_dict(), **facts}

    @classmethod
    def from_json(cls, data: Any, where: str = "placement") -> Placement:
        """The placement of :meth:`to_json`'s output (or of any table with a
        ``placement`` entry, such as a run's ``summary.json``)."""
        if not isinstance(data, Mapping) or not isinstance(data.get("placement"), Mapping):
            raise GraphError(f"{where}: expected a table with a 'placement' table task -> side")
        try:
            return cls.of(data["placement"])
        except GraphError as exc:
            raise GraphError(f"{where}: {exc}") from None

    def save(self, path: str | Path, **facts: Any) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_json(**facts), indent=2, sort_keys=True) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> Placement:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as exc:
            raise GraphError(f"placement file {str(path)!r}: {exc.strerror}") from None
        except ValueError as exc:
            raise GraphError(f"placement file {str(path)!r} is not JSON: {exc}") from None
        return cls.from_json(data, f"placement file {str(path)!r}")


# -- measured costs -----------------------------------------------------------------------
@dataclass
class SideCosts:
    """Measured costs per task and side, in seconds (``taskgraph.samples.robust_cost`` of
    the measured steps): ``cpu[task]`` a CPU task's compute, ``dispatch[task]`` and
    ``device[task]`` a GPU task's enqueue on the control thread and its device commands."""

    cpu: dict[str, float] = field(default_factory=dict)
    dispatch: dict[str, float] = field(default_factory=dict)
    device: dict[str, list[Command]] = field(default_factory=dict)

    def cost(self, task: str, side: str) -> float | None:
        """The task's time on ``side`` (a GPU task: dispatch plus device), None unmeasured."""
        if side == "cpu":
            return self.cpu.get(task)
        if task not in self.device:
            return None
        return self.dispatch.get(task, 0.0) + sum(c[2] for c in self.device[task])

    def fixed(self, overheads: Overheads | None = None, link: Link | None = None) -> FixedCosts:
        """A replay cost model of these tables."""
        return FixedCosts(
            cpu=dict(self.cpu),
            dispatch=dict(self.dispatch),
            device={k: list(v) for k, v in self.device.items()},
            overheads=overheads or Overheads(),
            link=link,
        )


class CostRecorder(Observer):
    """Records every task's compute, dispatch and device time per step (an observer for
    calibration runs); :meth:`costs` gives each task's ``robust_cost`` of the steps
    from step ``skip`` on."""

    wants_device_times = True
    wants_spans = True

    def __init__(self) -> None:
        self._cpu: dict[tuple[str, int], float] = {}
        self._dispatch: dict[tuple[str, int], float] = {}
        self._device: dict[tuple[str, int], list[Command]] = {}
        self._first: int | None = None

    def on_span(self, lane, step, task, kind, start_ns, end_ns, detail="") -> None:
        key, seconds = (task, step), (end_ns - start_ns) * 1e-9
        if self._first is None:
            self._first = step
        if kind is SpanKind.CPU:
            self._cpu[key] = self._cpu.get(key, 0.0) + seconds
        elif kind is SpanKind.DISPATCH:
            self._dispatch[key] = self._dispatch.get(key, 0.0) + seconds
        elif kind in (SpanKind.GPU_KERNEL, SpanKind.COPY, SpanKind.MAP):
            self._device.setdefault(key, []).append((detail, kind.value, seconds))

    def costs(self, skip: int = 1) -> SideCosts:
        first = (self._first or 0) + skip

        def medians(table: Mapping[tuple[str, int], Any], value: Callable[[Any], float]):
            by_task: dict[str, list[float]] = {}
            for (task, step), v in table.items():
                if step >= first:
                    by_task.setdefault(task, []).append(value(v))
            return {t: robust_cost(vs) for t, vs in by_task.items()}

        out = SideCosts(medians(self._cpu, float), medians(self._dispatch, float))
        totals = medians(self._device, lambda cmds: sum(c[2] for c in cmds))
        for (task, step), cmds in sorted(self._device.items()):
            if step >= first and task in totals:
                scale = totals[task] / max(sum(c[2] for c in cmds), 1e-12)
                out.device[task] = [(lab, kind, s * scale) for lab, kind, s in cmds]
        return out


def calibrate(
    graph: TaskGraph,
    run: Callable[[TaskGraph, int, Observer], Any],
    start: Placement | None = None,
    steps: int = CALIBRATION_STEPS,
) -> SideCosts:
    """Measure every task of ``graph`` on each side it may run on.

    ``run(pinned_graph, steps, observer)`` runs ``steps`` steps of a pinned graph on
    scratch data, reporting to ``observer``. It is called for ``start`` (default: every
    ``any`` task on the GPU) and for its flip, so each ``any`` task runs ``steps`` steps on
    each side; the first of each is dropped (warm-up). Returns each task's
    ``robust_cost`` per side."""
    start = start or Placement.uniform(graph, "gpu")
    merged = SideCosts()
    for placement in (start, start.flipped()):
        recorder = CostRecorder()
        run(placement.apply(graph), steps, recorder)
        measured = recorder.costs(skip=1 if steps > 1 else 0)
        mine = placement.as_dict()
        for table, new in (
            (merged.cpu, measured.cpu),
            (merged.dispatch, measured.dispatch),
            (merged.device, measured.device),
        ):
            for task, value in new.items():
                # Pinned tasks take the start placement's figures (the run that is kept).
                if task in mine or task not in table:
                    table[task] = value  # type: ignore[assignment]
    return merged


class PlacedCosts:
    """A replay cost model for every placement: a free task placed on a side asks the
    model ``models[(task, side)]`` (a fit of a run that had it on that side), every other
    question goes to ``base`` (the pinned tasks, the overheads, the link, the kernel
    waits and the CPU tasks' slowdown curve)."""

    def __init__(self, base: CostModel, models: Mapping[tuple[str, str], CostModel]):
        self.base, self.models = base, dict(models)
        self.overheads = base.overheads
        self.link = base.link

    def __getattr__(self, name: str) -> Any:
        # The optional parts of a cost model the replay reads with getattr (the kernel
        # waits, the CPU tasks' slowdown curve and where it was fitted) are the base's: a
        # fit that took its CPU work out under a curve is replayed under it.
        if name == "base":  # not set yet (copying, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.base, name)

    def _model(self, task: str, kind: str) -> CostModel:
        return self.models.get((task, "cpu" if kind == "cpu" else "gpu"), self.base)

    def work_s(self, task: str, kind: str, step: int) -> float | None:
        return self._model(task, kind).work_s(task, kind, step)

    def dispatch_s(self, task: str, kind: str, step: int) -> float | None:
        return self._model(task, kind).dispatch_s(task, kind, step)

    def commands(self, task: str, kind: str, step: int) -> list[Command] | None:
        return self._model(task, kind).commands(task, kind, step)

    def launch_s(self, task: str) -> float | None:
        return self._model(task, "kernel").launch_s(task)

    def overheads_for(self, step: int) -> Overheads:
        return self.base.overheads_for(step)


# -- prediction -----------------------------------------------------------------------------
def predict_step(
    graph: TaskGraph,
    placement: Placement,
    costs: CostModel,
    machine: Machine,
    memory: str,
    handles: Mapping[str, Any],
    cpu_workers: int | None = None,
    steps: int = PREDICT_STEPS,
) -> float:
    """The replayed step of ``graph`` under ``placement`` in s: the median over ``steps``
    replayed steps but the first, with ``costs`` on ``machine`` and the transfers
    ``memory`` (``copy``, ``mapped``, ``svm`` or ``host``) inserts for that placement.
    ``handles`` gives each handle's ``[nbytes, rows]`` (the copies' sizes)."""
    pinned = placement.apply(graph)
    description = describe_graph(pinned)
    description["handles"] = {k: list(v) for k, v in handles.items()}
    plan = plan_replay(description, memory, {t.name: t.cost_hint for t in pinned})
    replay = ReplayExecutor(machine, costs, cpu_workers=cpu_workers)
    replay.run(plan.graph, None, steps)
    times = replay.step_times_s[1:] or replay.step_times_s
    return float(statistics.median(times))


def crossing_transfers(
    graph: TaskGraph, handles: Mapping[str, Any], link: Link | None
) -> Callable[[str, str], float]:
    """``transfer_s(u, v)``: seconds to move over ``link`` what task ``u`` writes and task
    ``v`` reads, should they run on different sides (0 without a link: zero-copy)."""

    def transfer_s(u: str, v: str) -> float:
        if link is None:
            return 0.0
        nbytes = 0
        for w in graph[u].write_refs:
            for r in graph[v].read_refs:
                if w.overlaps(r) and w.base in handles:
                    lo, hi = max(w.lo, r.lo), min(w.hi, r.hi)
                    nbytes += handle_bytes(handles, w.base, lo, hi)
        return link.transfer_s(nbytes) if nbytes else 0.0

    return transfer_s


def heft(
    graph: TaskGraph,
    cost: Callable[[str, str], float],
    transfer_s: Callable[[str, str], float],
    cpu_workers: int,
) -> tuple[Placement, float]:
    """The greedy earliest-finish-time placement (HEFT) and its own estimate of the step.

    ``cost(task, side)`` is a task's time on a side (a GPU task's dispatch plus device
    time); ``transfer_s(u, v)`` what a dependency costs when its two tasks are on
    different sides. Tasks are taken by upward rank (mean cost plus the longest mean path
    to the step's end), each put on the side where it would finish first: the one device
    queue or the earliest free of ``cpu_workers`` workers."""
    dag = graph.scheduling_dag()
    order = {n: i for i, n in enumerate(graph.names)}

    def mean_cost(name: str) -> float:
        sides = [s.value for s in graph[name].sides]
        return sum(cost(name, s) for s in sides) / len(sides)

    rank: dict[str, float] = {}
    for name in reversed(list(_topological(dag, order))):
        tail = max((transfer_s(name, s) / 2 + rank[s] for s in dag.successors(name)), default=0.0)
        rank[name] = mean_cost(name) + tail
    finish: dict[str, float] = {}
    side_of: dict[str, str] = {}
    gpu_free, workers = 0.0, [0.0] * max(cpu_workers, 1)
    pending = {n: dag.in_degree(n) for n in graph.names}
    ready = [n for n, c in pending.items() if c == 0]
    while ready:
        ready.sort(key=lambda n: (-rank[n], order[n]))
        name = ready.pop(0)
        best: tuple[float, float, str] | None = None
        for side in (s.value for s in graph[name].sides):
            arrive = max(
                (
                    finish[p] + (transfer_s(p, name) if side_of[p] != side else 0.0)
                    for p in dag.predecessors(name)
                ),
                default=0.0,
            )
            free = gpu_free if side == "gpu" else min(workers)
            start = max(arrive, free)
            end = start + cost(name, side)
            if best is None or end < best[0]:
                best = (end, start, side)
        assert best is not None
        end, _, side = best
        finish[name], side_of[name] = end, side
        if side == "gpu":
            gpu_free = end
        else:
            workers[workers.index(min(workers))] = end
        for s in dag.successors(name):
            pending[s] -= 1
            if pending[s] == 0:
                ready.append(s)
    placement = Placement.of({n: side_of[n] for n in graph.unplaced()})
    return placement, max(finish.values(), default=0.0)


def _topological(dag: Any, order: Mapping[str, int]) -> list[str]:
    import networkx as nx

    return list(nx.lexicographical_topological_sort(dag, key=order.__getitem__))


# -- search ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Candidate:
    """A placement the search evaluated: its predicted step (s) and where it came from."""

    placement: Placement
    predicted_s: float
    origin: str


@dataclass(frozen=True)
class Choice:
    """The search's outcome: the chosen candidate, the start's, every one evaluated in
    the order evaluated, and why the chosen one (one line). ``spread_s``: the spread (s)
    of the predictions between draws of calibration samples the best's gain was weighed
    against (None: not weighed)."""

    chosen: Candidate
    start: Candidate
    candidates: tuple[Candidate, ...]
    reason: str
    spread_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        def row(c: Candidate) -> dict[str, Any]:
            return {
                "placement": c.placement.as_dict(),
                "predicted_s": c.predicted_s,
                "origin": c.origin,
            }

        return {
            "chosen": row(self.chosen),
            "start": row(self.start),
            "candidates": [row(c) for c in self.candidates],
            "reason": self.reason,
            "spread_s": self.spread_s,
        }


def choose(
    graph: TaskGraph,
    predict: Callable[[Placement], float],
    start: Placement | None = None,
    baseline: Placement | None = None,
    margin: float = MARGIN,
    confirm: Callable[[Placement], Sequence[float]] | None = None,
) -> Choice:
    """Search the placements of ``graph``'s ``any`` tasks for the shortest predicted step.

    ``predict(placement)`` gives a placement's step in s (:func:`predict_step` with fixed
    arguments). Evaluated: ``start`` (default: every task on the GPU), every task on each
    side, ``baseline`` (the HEFT placement, when given), then local search from the best:
    each round flips every task alone and moves to the best flip while it shortens the
    step. The best is chosen when predicted ``margin`` faster than ``start`` and, with
    ``confirm`` (a placement's predicted steps, s, under each of a fixed series of draws
    of the calibration samples), when its gain also exceeds the larger
    ``taskgraph.samples.prediction_spread`` of the two placements' draws; else ``start``."""
    free = graph.unplaced()
    start = start or Placement.uniform(graph, "gpu")
    start.check(graph)
    seen: dict[Placement, Candidate] = {}

    def evaluate(p: Placement, origin: str) -> Candidate:
        if p not in seen:
            seen[p] = Candidate(p, float(predict(p)), origin)
        return seen[p]

    first = evaluate(start, "start")
    for side in _SIDE_NAMES:
        evaluate(Placement.uniform(graph, side), f"all {side}")
    if baseline is not None:
        evaluate(baseline, "HEFT")
    best = min(seen.values(), key=lambda c: c.predicted_s)
    for _ in range(2 * len(free)):
        flips = [
            evaluate(
                best.placement.with_side(n, "cpu" if best.placement.side(n) == "gpu" else "gpu"),
                f"local search: flip {n}",
            )
            for n in free
        ]
        better = min(flips, key=lambda c: c.predicted_s, default=best)
        if better.predicted_s >= best.predicted_s:
            break
        best = better
    gain = first.predicted_s - best.predicted_s
    spread: float | None = None
    if best.placement != start and best.predicted_s < first.predicted_s * (1.0 - margin):
        if confirm is not None:
            spread = max(
                prediction_spread(confirm(start)), prediction_spread(confirm(best.placement))
            )
        if spread is not None and gain <= spread:
            chosen = first
            reason = (
                f"the best placement's predicted gain, {gain * 1e3:.3f} ms "
                f"({best.predicted_s * 1e3:.3f} ms against the start's "
                f"{first.predicted_s * 1e3:.3f} ms, {best.origin}), is within the "
                f"predictions' spread between calibration samples, {spread * 1e3:.3f} ms"
            )
        else:
            moved = ", ".join(start.differences(best.placement))
            reason = (
                f"predicted {best.predicted_s * 1e3:.3f} ms against "
                f"{first.predicted_s * 1e3:.3f} ms for the start placement ({best.origin}; "
                f"moves {moved})"
            )
            if spread is not None:
                reason += (
                    f", more than the spread between calibration samples, {spread * 1e3:.3f} ms"
                )
            chosen = best
    else:
        chosen = first
        reason = (
            f"no placement predicted {margin:.0%} faster than the start's "
            f"{first.predicted_s * 1e3:.3f} ms "
            f"(best {best.predicted_s * 1e3:.3f} ms, {best.origin})"
        )
    return Choice(chosen, first, tuple(seen.values()), reason, spread)
