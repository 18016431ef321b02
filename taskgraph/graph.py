"""The task graph: tasks in the order they were added, with inferred dependencies.

Dependencies follow the data, as in StarPU's sequential task flow: a task added after
another depends on it when one writes a handle the other reads (read-after-write), reads
a handle the other later writes (write-after-read), or both write it (write-after-write).
Explicit predecessors (``Task.after``) are added on top. The graph is a networkx
``DiGraph`` whose edges carry the hazards that caused them.

Double buffering is declared, not copied: :meth:`TaskGraph.swap_after_step` names two
handles whose storage the executor exchanges between steps, so a step that writes ``x_next``
from ``x`` hands its result to the next step as ``x`` without a copy kernel.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable, Mapping
from typing import Any

import networkx as nx

from .errors import GraphError
from .task import Affinity, Task

RAW, WAR, WAW, EXPLICIT = "read-after-write", "write-after-read", "write-after-write", "explicit"


class TaskGraph:
    """A step of work as a DAG of :class:`Task` nodes.

    The same graph runs once per step; data handles carry state from one step to the next.
    """

    def __init__(self, name: str = "graph"):
        self.name = name
        self._tasks: dict[str, Task] = {}
        self.dag = nx.DiGraph()
        #: Pairs of handles whose storage is exchanged after every step, in order.
        self.swaps: list[tuple[str, str]] = []

    # -- building -----------------------------------------------------------------
    def add(self, task: Task) -> Task:
        """Add ``task`` after every task already in the graph and infer its dependencies."""
        if task.name in self._tasks:
            raise GraphError(f"duplicate task name {task.name!r} in graph {self.name!r}")
        self.dag.add_node(task.name, task=task)
        for earlier in self._tasks.values():
            hazards = _hazards(earlier, task)
            if hazards:
                self._link(earlier.name, task.name, hazards)
        self._tasks[task.name] = task
        return task

    def add_task(
        self,
        name: str,
        fn: Callable[[Any], Any] | None,
        affinity: Affinity | str,
        reads: Iterable[str] = (),
        writes: Iterable[str] = (),
        after: Iterable[str] = (),
        cost_hint: float = 1e-4,
        impls: Mapping[str, Callable[[Any], Any]] | None = None,
        **meta: Any,
    ) -> Task:
        """Build a :class:`Task` from the arguments and :meth:`add` it (``fn`` None and
        ``impls`` for a task with one implementation per side)."""
        return self.add(
            Task(
                name,
                fn,
                affinity,
                tuple(reads),
                tuple(writes),
                tuple(after),
                cost_hint,
                meta,
                dict(impls or {}),  # type: ignore[arg-type]
            )
        )

    def swap_after_step(self, a: str, b: str) -> None:
        """Exchange the storage of handles ``a`` and ``b`` after every step (double
        buffering): what the step wrote to ``b`` is ``a`` in the next step, and the old
        ``a`` becomes the space ``b`` is written to. Both must be whole handles of the
        same shape and dtype (checked when the graph runs on a store)."""
        for name in (a, b):
            if not isinstance(name, str) or not name or "[" in name:
                raise GraphError(
                    f"swap_after_step needs two whole handle names, got {name!r} "
                    f"in graph {self.name!r}"
                )
        if a == b:
            raise GraphError(f"swap_after_step: handle {a!r} cannot swap with itself")
        taken = {h for pair in self.swaps for h in pair}
        for name in (a, b):
            if name in taken:
                raise GraphError(f"handle {name!r} already swaps after each step")
        self.swaps.append((a, b))

    def _link(self, u: str, v: str, hazards: set[str]) -> None:
        if self.dag.has_edge(u, v):
            self.dag.edges[u, v]["hazards"] |= hazards
        else:
            self.dag.add_edge(u, v, hazards=set(hazards))

    # -- queries ------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._tasks)

    def __contains__(self, name: object) -> bool:
        return name in self._tasks

    def __iter__(self):
        return iter(self._tasks.values())

    def __getitem__(self, name: str) -> Task:
        return self._tasks[name]

    @property
    def names(self) -> list[str]:
        """Task names in the order they were added."""
        return list(self._tasks)

    def handles(self) -> set[str]:
        """Base names of every handle a task reads or writes."""
        return {r.base for t in self for r in (*t.read_refs, *t.write_refs)}

    def edges(self) -> dict[tuple[str, str], set[str]]:
        """Every dependency ``(before, after) -> hazards``, explicit ones included."""
        self._add_explicit()
        return {(u, v): set(d["hazards"]) for u, v, d in self.dag.edges(data=True)}

    # -- validation ---------------------------------------------------------------
    def validate(self, initial: Iterable[str] = (), held: Collection[str] | None = None) -> None:
        """Raise :class:`GraphError` naming the problem, or return when the graph can run.

        Args:
            initial: names of handles that hold a value before the first step.
            held: names of the handles a data store holds; when given, every handle a
                task reads or writes must be one of them (an executor runs a graph on
                a store, and a task touching a handle it lacks would fail, or worse,
                order nothing, mid-run).
        """
        self._add_explicit()
        if not nx.is_directed_acyclic_graph(self.dag):
            cycle = nx.find_cycle(self.dag)
            names = " -> ".join([u for u, _ in cycle] + [cycle[0][0]])
            raise GraphError(f"graph {self.name!r} has a cycle: {names}")
        if held is not None:
            self._check_held(held)
        provided = set(initial)
        written: list = []
        for task in self._tasks.values():
            for ref, name in zip(task.read_refs, task.reads, strict=True):
                if ref.base in provided:
                    continue
                if not any(w.overlaps(ref) for w in written):
                    later = [t.name for t in self if any(w.overlaps(ref) for w in t.write_refs)]
                    hint = (
                        f" (only later tasks write it: {', '.join(later)})"
                        if later
                        else " (no task writes it)"
                    )
                    raise GraphError(
                        f"task {task.name!r} reads handle {name!r}, which has no initial value "
                        f"and no earlier task writes{hint}"
                    )
            written.extend(task.write_refs)

    def _check_held(self, held: Collection[str]) -> None:
        held = set(held)
        for task in self._tasks.values():
            for verb, names, refs in (
                ("reads", task.reads, task.read_refs),
                ("writes", task.writes, task.write_refs),
            ):
                for ref, name in zip(refs, names, strict=True):
                    if ref.base not in held:
                        raise GraphError(
                            f"task {task.name!r} {verb} handle {name!r}, which the data "
                            f"store does not hold (it holds {_listing(held)})"
                        )

    def _add_explicit(self) -> None:
        for task in self._tasks.values():
            for before in task.after:
                if before not in self._tasks:
                    raise GraphError(
                        f"task {task.name!r} must run after {before!r}, "
                        f"which is not a task of graph {self.name!r}"
                    )
                if before == task.name:
                    raise GraphError(f"task {task.name!r} is listed as its own predecessor")
                self._link(before, task.name, {EXPLICIT})

    def unplaced(self) -> list[str]:
        """The tasks of affinity ``any``, in the order added: a placement must pin them
        (``taskgraph.placement.Placement.apply``) before the graph runs."""
        return [t.name for t in self if t.affinity is Affinity.ANY]

    def check_placed(self) -> None:
        """Raise :class:`GraphError` naming the first ``any`` task, if there is one."""
        free = self.unplaced()
        if free:
            raise GraphError(
                f"graph {self.name!r}: task {free[0]!r} has affinity 'any' and no side "
                f"({len(free)} such task(s)): pin them with a taskgraph.Placement "
                "(Placement.apply) before running the graph"
            )

    # -- scheduling helpers --------------------------------------------------------
    def scheduling_dag(self) -> nx.DiGraph:
        """The transitive reduction of the dependencies: the edges a scheduler must honour.

        Dropping an implied edge is safe because an in-order device queue completes GPU
        tasks in the order they were enqueued.
        """
        self.validate_structure()
        reduced = nx.transitive_reduction(self.dag)
        reduced.add_nodes_from(self.dag.nodes(data=True))
        return reduced

    def validate_structure(self) -> None:
        """Validate cycles and explicit predecessors, but not initial values."""
        self._add_explicit()
        if not nx.is_directed_acyclic_graph(self.dag):
            self.validate()

    def priorities(
        self, durations: Mapping[str, float] | None = None, dag: nx.DiGraph | None = None
    ) -> dict[str, float]:
        """Longest remaining path, in seconds, from each task's start to the step's end.

        Args:
            durations: measured seconds per task; tasks without a figure use ``cost_hint``.
            dag: the edges to follow; the transitive reduction gives the same answer faster.
        """
        return bottom_levels(
            dag if dag is not None else self.dag,
            reversed(list(nx.topological_sort(self.dag))),
            durations or {},
            {t.name: t.cost_hint for t in self},
        )

    def critical_path(self, durations: Mapping[str, float] | None = None) -> list[str]:
        """The chain of tasks that sets the step's length under ``durations``."""
        rank = self.priorities(durations)
        if not rank:
            return []
        sources = [n for n in self.dag if self.dag.in_degree(n) == 0]
        path = [max(sources, key=rank.__getitem__)]
        while True:
            nxt = list(self.dag.successors(path[-1]))
            if not nxt:
                return path
            path.append(max(nxt, key=rank.__getitem__))


def _hazards(earlier: Task, later: Task) -> set[str]:
    found = set()
    for w in earlier.write_refs:
        if any(w.overlaps(r) for r in later.read_refs):
            found.add(RAW)
        if any(w.overlaps(x) for x in later.write_refs):
            found.add(WAW)
    for r in earlier.read_refs:
        if any(r.overlaps(x) for x in later.write_refs):
            found.add(WAR)
    return found


def _listing(names: Collection[str], limit: int = 8) -> str:
    """A short, sorted list of names for an error message."""
    if not names:
        return "no handles"
    shown = sorted(names)
    more = f", ... ({len(shown)} in all)" if len(shown) > limit else ""
    return ", ".join(shown[:limit]) + more


def bottom_levels(dag, reverse_topological, durations, hints) -> dict[str, float]:
    """Longest path from each node to a sink, node weights from ``durations`` or ``hints``."""
    rank: dict[str, float] = {}
    succ = dag.succ
    for name in reverse_topological:
        own = durations.get(name, hints[name])
        rank[name] = own + max((rank[s] for s in succ[name]), default=0.0)
    return rank
