"""What a GPU task returns, read as OpenCL events: the result contract, the marker that
stands for a task that returned none, and the span kind of each command.

A GPU task returns the events that complete it (an event, a list of events or of
``(label, event)`` pairs, or None). When it returns none, a marker enqueued after it
stands for its completion, so the in-order queue tells when everything it enqueued is
done; any other return value fails the task with a ``TypeError`` naming what it got.
pyopencl is imported on first use, so that graphs without GPU tasks need no OpenCL.
"""

from __future__ import annotations

import reprlib
from typing import Any

from .observer import SpanKind

_EVENT_TYPE: list[type] = []
_RESULT_CONTRACT = "an OpenCL event, a list of events or of (label, event) pairs, or None"
_short_repr = reprlib.Repr()
_short_repr.maxstring = _short_repr.maxother = 60


def _event_type() -> type:
    """``pyopencl.Event``, imported on first use."""
    if not _EVENT_TYPE:
        import pyopencl as cl

        _EVENT_TYPE.append(cl.Event)
    return _EVENT_TYPE[0]


def is_pair(item: Any, event: type) -> bool:
    return (
        isinstance(item, tuple)
        and len(item) == 2
        and isinstance(item[0], str)
        and (item[1] is None or isinstance(item[1], event))
    )


def as_events(result: Any, task: str) -> list[Any]:
    """A GPU task's result as a list of events or ``(label, event)`` pairs.

    ``None``, and ``None`` items (or pairs with no event) for commands that enqueued
    nothing, are dropped. Anything else raises ``TypeError`` naming the task and what it
    returned, so that the failure reads as the task's own, not as an OpenCL cast error
    at the next wait.
    """
    if result is None:
        return []
    event = _event_type()
    if isinstance(result, event):
        return [result]
    if is_pair(result, event):
        return [] if result[1] is None else [result]
    if isinstance(result, (list, tuple)):
        events = []
        for i, item in enumerate(result):
            if item is None or (is_pair(item, event) and item[1] is None):
                continue
            if not (isinstance(item, event) or is_pair(item, event)):
                raise TypeError(
                    f"GPU task {task!r} returned a {type(result).__name__} whose item {i} is "
                    f"{type(item).__name__} {_short_repr.repr(item)}; expected {_RESULT_CONTRACT}"
                )
            events.append(item)
        return events
    raise TypeError(
        f"GPU task {task!r} returned {type(result).__name__} {_short_repr.repr(result)}; "
        f"expected {_RESULT_CONTRACT}"
    )


def completion_events(result: Any, task: str, queue: Any) -> list[Any]:
    """What tells the host that GPU task ``task`` is complete: its events, or a marker
    enqueued after it when it returned none. The queue is in order, so the marker
    completes once everything the task enqueued has, whether the task enqueued nothing
    or forgot to return its events."""
    events = as_events(result, task)
    if events:
        return events
    import pyopencl as cl

    return [cl.enqueue_marker(queue)]


def plain_events(events: list[Any]) -> list[Any]:
    """The events of ``events`` with their labels dropped."""
    return [e[1] if isinstance(e, tuple) else e for e in events]


_KIND_BY_COMMAND: dict[int, SpanKind | None] = {}


def profile_times(event: Any) -> tuple[int, int]:
    """A finished command's device start and end (ns, the device's clock), from its OpenCL
    profiling information; raises for an event without it (a user event). Asked of the
    event directly: ``event.profile.start`` costs about 15 times as much in pyopencl."""
    import pyopencl as cl

    info = cl.profiling_info
    return event.get_profiling_info(info.START), event.get_profiling_info(info.END)


def span_kind(event: Any) -> SpanKind | None:
    """The span kind of an OpenCL command: kernel, copy or map; None for a marker or
    barrier, which does no work of its own."""
    if not _KIND_BY_COMMAND:
        import pyopencl as cl

        ct = cl.command_type
        for name in ("NDRANGE_KERNEL", "TASK", "NATIVE_KERNEL"):
            if hasattr(ct, name):
                _KIND_BY_COMMAND[getattr(ct, name)] = SpanKind.GPU_KERNEL
        for name in ("MAP_BUFFER", "MAP_IMAGE", "UNMAP_MEM_OBJECT"):
            if hasattr(ct, name):
                _KIND_BY_COMMAND[getattr(ct, name)] = SpanKind.MAP
        for name in ("MARKER", "BARRIER"):
            if hasattr(ct, name):
                _KIND_BY_COMMAND[getattr(ct, name)] = None
    return _KIND_BY_COMMAND.get(event.command_type, SpanKind.COPY)
