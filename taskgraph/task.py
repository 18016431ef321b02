"""Tasks and data-handle names.

A :class:`Task` is one phase of a step: a function, the device it runs on, and the data
handles it reads and writes. Handles are plain names. A handle may be split into equal
parts with the suffix ``[i/n]`` ("part i of n"): ``force[0/2]`` and ``force[1/2]`` are
disjoint, so two tasks may write them at once, while ``force`` overlaps every part.

A GPU task's kernel arguments can be declared once with their access mode (:class:`In`,
:class:`Out`, :class:`InOut`, :class:`Unused`; any other argument is a scalar), and the
task's reads and writes derived from them (:func:`kernel_access`), so the two cannot
disagree.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, ClassVar

from .errors import GraphError


class Affinity(str, enum.Enum):
    """Where a task runs: the GPU control thread (``gpu``), a CPU worker (``cpu``), or
    either (``any``: the task has an implementation for each side and a placement
    chooses one, ``taskgraph.placement``)."""

    GPU = "gpu"
    CPU = "cpu"
    ANY = "any"

    @classmethod
    def parse(cls, value: Affinity | str, task: str = "?") -> Affinity:
        if isinstance(value, Affinity):
            return value
        try:
            return cls(str(value).lower())
        except ValueError:
            raise GraphError(
                f"task {task!r}: unknown affinity {value!r} (expected 'gpu', 'cpu' or 'any')"
            ) from None


#: The two sides a task can be placed on, in the order placements list them.
SIDES = (Affinity.GPU, Affinity.CPU)

_PART = re.compile(r"^(?P<base>[^\[\]]+)\[(?P<i>\d+)/(?P<n>\d+)\]$")


@dataclass(frozen=True)
class HandleRef:
    """A reference to a handle or to an equal part of it: ``base`` and ``[lo, hi)`` of 1."""

    base: str
    lo: Fraction
    hi: Fraction

    @classmethod
    def parse(cls, name: str, task: str = "?") -> HandleRef:
        if not isinstance(name, str) or not name:
            raise GraphError(f"task {task!r}: handle name must be a non-empty string, got {name!r}")
        m = _PART.match(name)
        if m is None:
            if "[" in name or "]" in name:
                raise GraphError(
                    f"task {task!r}: handle {name!r} is malformed (parts are written 'name[i/n]')"
                )
            return cls(name, Fraction(0), Fraction(1))
        i, n = int(m["i"]), int(m["n"])
        if n <= 0 or i >= n:
            raise GraphError(f"task {task!r}: handle {name!r} names part {i} of {n}")
        return cls(m["base"], Fraction(i, n), Fraction(i + 1, n))

    def overlaps(self, other: HandleRef) -> bool:
        return self.base == other.base and self.lo < other.hi and other.lo < self.hi


def part(base: str, i: int, n: int) -> str:
    """The name of part ``i`` of ``n`` of handle ``base`` (``n == 1`` gives ``base``)."""
    return base if n == 1 else f"{base}[{i}/{n}]"


def part_range(length: int, i: int, n: int) -> tuple[int, int]:
    """Index range ``[lo, hi)`` of part ``i`` of ``n`` of an axis of ``length`` elements.

    The same split that ``part`` names, so that tasks and kernels agree on the slices.
    """
    return (length * i) // n, (length * (i + 1)) // n


@dataclass
class Task:
    """One node of a task graph.

    Attributes:
        name: unique within its graph.
        fn: ``fn(ctx) -> None`` for CPU tasks; for GPU tasks ``fn(ctx)`` enqueues work on
            ``ctx.queue`` without blocking and returns the OpenCL event(s) that complete it
            (an event, a list of events or of ``(label, event)`` pairs, the label naming
            the kernel in the timeline, or None, for which the executor enqueues a
            marker that completes after whatever the task enqueued). The scheduler
            trusts the events: return at least the last command's.
            None when ``impls`` gives the implementations.
        affinity: ``gpu``, ``cpu`` or ``any`` (runs where a placement puts it).
        reads, writes: handle names (see the module docstring for parts); the same for
            every implementation.
        after: names of tasks that must finish first, beyond the inferred dependencies.
        cost_hint: a guess of the duration in seconds, used for priorities before any
            duration has been measured.
        impls: one implementation per side, ``{"gpu": enqueue_fn, "cpu": cpu_fn}`` (each
            with the contract of ``fn`` for its side). An ``any`` task needs both; a pinned
            task may give its own side's here instead of ``fn``. Empty: ``fn`` alone.
    """

    name: str
    fn: Callable[[Any], Any] | None
    affinity: Affinity | str
    reads: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()
    after: tuple[str, ...] = ()
    cost_hint: float = 1e-4
    meta: dict[str, Any] = field(default_factory=dict)
    impls: dict[Affinity, Callable[[Any], Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise GraphError(f"task name must be a non-empty string, got {self.name!r}")
        self.affinity = Affinity.parse(self.affinity, self.name)
        self.impls = _implementations(self.name, self.impls)
        self._check_implementations()
        self.reads = _names(self.reads, self.name, "reads")
        self.writes = _names(self.writes, self.name, "writes")
        self.after = _names(self.after, self.name, "after")
        self.read_refs = tuple(HandleRef.parse(h, self.name) for h in self.reads)
        self.write_refs = tuple(HandleRef.parse(h, self.name) for h in self.writes)

    def _check_implementations(self) -> None:
        name, impls = self.name, self.impls
        if self.affinity is Affinity.ANY:
            if self.fn is not None:
                raise GraphError(
                    f"task {name!r}: affinity 'any' takes its implementations in impls "
                    "(one per side), not fn"
                )
            for side in SIDES:
                if side not in impls:
                    given = ", ".join(repr(s.value) for s in impls) or "none"
                    raise GraphError(
                        f"task {name!r}: affinity 'any' needs a {side.value!r} "
                        f"implementation (impls gives {given})"
                    )
            return
        affinity = Affinity(self.affinity)
        own = impls.get(affinity)
        if self.fn is None:
            if own is None:
                raise GraphError(
                    f"task {name!r}: no implementation for its affinity "
                    f"{affinity.value!r} (give fn or impls[{affinity.value!r}])"
                )
            self.fn = own
        elif own is not None and own is not self.fn:
            raise GraphError(
                f"task {name!r}: fn and impls[{affinity.value!r}] are different functions"
            )
        if not callable(self.fn):
            raise GraphError(f"task {name!r}: fn must be callable, got {self.fn!r}")

    @property
    def sides(self) -> tuple[Affinity, ...]:
        """The sides the task may run on: both for ``any``, else its affinity."""
        return SIDES if self.affinity is Affinity.ANY else (Affinity(self.affinity),)

    def implementation(self, side: Affinity | str) -> Callable[[Any], Any]:
        """The function that runs the task on ``side`` (``gpu`` or ``cpu``)."""
        wanted = Affinity.parse(side, self.name)
        if wanted not in self.sides:
            raise GraphError(
                f"task {self.name!r} runs on {Affinity(self.affinity).value!r} only, "
                f"not {wanted.value!r}"
            )
        fn = self.impls.get(wanted) or self.fn
        assert fn is not None  # __post_init__ checked every allowed side
        return fn

    def pinned(self, side: Affinity | str) -> Task:
        """The task pinned to ``side`` with that side's implementation: same name, reads,
        writes, predecessors and hint; ``meta["placed"]`` says it was placed."""
        wanted = Affinity.parse(side, self.name)
        fn = self.implementation(wanted)
        meta = dict(self.meta)
        if self.affinity is Affinity.ANY:
            meta["placed"] = wanted.value
        return Task(
            self.name, fn, wanted, self.reads, self.writes, self.after, self.cost_hint, meta
        )


def _implementations(task: str, impls: Any) -> dict[Affinity, Callable[[Any], Any]]:
    """``impls`` keyed by side, each checked callable; raises naming ``task``."""
    if impls is None:
        return {}
    if not hasattr(impls, "items"):
        raise GraphError(f"task {task!r}: impls must map 'gpu'/'cpu' to functions, got {impls!r}")
    out: dict[Affinity, Callable[[Any], Any]] = {}
    for key, fn in impls.items():
        side = Affinity.parse(key, task)
        if side not in SIDES:
            raise GraphError(f"task {task!r}: impls keys are 'gpu' and 'cpu', got {key!r}")
        if not callable(fn):
            raise GraphError(
                f"task {task!r}: the {side.value!r} implementation must be callable, got {fn!r}"
            )
        out[side] = fn
    return out


def _names(value: Iterable[str] | str, task: str, what: str) -> tuple[str, ...]:
    if isinstance(value, str):
        return (value,)
    try:
        return tuple(value)
    except TypeError:
        raise GraphError(f"task {task!r}: {what} must be a list of names, got {value!r}") from None


_FAMILY = re.compile(r"^(?P<base>.*?)(\[[^\[\]]*\])?(#\d+)?$")


def task_family(name: str) -> str:
    """A task's family: its name without a part suffix ``[i]`` or a ``#n`` uniquifier
    (``collide_ls[2]`` -> ``collide_ls``, ``d2h:force[0/2]`` -> ``d2h:force``)."""
    m = _FAMILY.match(name)
    return m["base"] if m and m["base"] else name


# -- kernel arguments ----------------------------------------------------------------------
@dataclass(frozen=True)
class HandleArg:
    """A kernel argument that is a handle's buffer, with what the kernel does to it.

    A kernel gets a whole buffer, so ``handle`` is a whole handle name (no ``[i/n]``).
    The subclasses say the access: :class:`In`, :class:`Out`, :class:`InOut`, :class:`Unused`.
    """

    handle: str
    reads: ClassVar[bool] = False
    writes: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if type(self) is HandleArg:
            raise GraphError("a kernel argument's access is In, Out, InOut or Unused")
        if not isinstance(self.handle, str) or not self.handle or "[" in self.handle:
            raise GraphError(
                f"{type(self).__name__}: a kernel argument is a whole handle name, "
                f"got {self.handle!r}"
            )


class In(HandleArg):
    """A buffer the kernel reads."""

    reads = True


class Out(HandleArg):
    """A buffer the kernel writes, none of whose values it reads from before the task."""

    writes = True


class InOut(HandleArg):
    """A buffer the kernel reads and writes."""

    reads = True
    writes = True


class Unused(HandleArg):
    """A buffer bound to an argument that this build of the kernel ignores (a variant
    compiled without the feature that uses it): neither read nor written."""


def kernel_access(kernels: Iterable[Iterable[Any]]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The ``(reads, writes)`` of a GPU task whose kernels run in order with these
    argument lists (non-:class:`HandleArg` arguments are scalars and ignored).

    A handle is read when a kernel reads it before any kernel of the task has written it
    (a value the task takes in; one that an earlier kernel of the task produced is
    internal); a handle is written when any kernel writes it. Each in first-use order.
    """
    reads: dict[str, None] = {}
    writes: dict[str, None] = {}
    for args in kernels:
        handles = [a for a in args if isinstance(a, HandleArg)]
        for arg in handles:
            if arg.reads and arg.handle not in writes:
                reads[arg.handle] = None
        for arg in handles:
            if arg.writes:
                writes[arg.handle] = None
    return tuple(reads), tuple(writes)
