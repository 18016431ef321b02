"""Kinds of span, what counts as work, busy time and device activity, what an idle or
wait span waited for and how much of it was wake-up latency: the one definition that the
timeline statistics (:mod:`profiles.stats`) and the run's aggregates
(:mod:`profiles.aggregate`) share."""

from __future__ import annotations

#: Kinds that count as a task's own work (not waiting, not idling).
WORK_KINDS = ("cpu", "gpu_kernel", "copy", "map")

#: Kinds during which a lane counts as busy for :func:`~profiles.stats.utilisation` (a
#: GPU task's dispatch is the control thread's work, unlike in its work time).
BUSY_KINDS = ("cpu", "dispatch", "gpu_kernel", "copy", "map")

#: Kinds of the device's own spans on the queue lane that count as device activity in
#: :func:`~profiles.stats.overlap_fraction`.
DEVICE_KINDS = ("gpu_kernel", "copy")

#: Cause of an idle span with an empty ``detail``: the thread had nothing to run from the
#: step's start (or its previous task) and what it ran next was ready from the start.
STEP_START_CAUSE = "step start"


def span_idle_cause(kind: str, task: str, detail: str) -> str | None:
    """What an ``idle`` or ``wait`` span was waiting for: an idle span's ``detail`` (the
    task whose completion released what the thread ran next), :data:`STEP_START_CAUSE`
    when that is empty; ``"wait:" + task`` for a wait span (the control thread blocked on
    that GPU task's OpenCL events). None for other kinds."""
    if kind == "idle":
        return detail or STEP_START_CAUSE
    if kind == "wait":
        return f"wait:{task}"
    return None


#: Cause of the part of an idle or wait span that came after what it waited for was done:
#: a wait that returned after its events' device end, or a thread that stayed idle after
#: the task that released its next task had ended (waking, locking, the GIL).
WAKE_UP_CAUSE = "wake-up"


def wake_up_ns(rows, waiting) -> list[int]:
    """Per row index in ``waiting``, the ns at the end of that idle or wait span that is
    wake-up latency (:data:`WAKE_UP_CAUSE`), 0 where there is none or it is unknown.

    ``rows`` are ``(step, lane, task, kind, start_ns, end_ns, detail)`` tuples (kinds as
    strings or ``SpanKind``) holding the work spans of the steps concerned. A task is done
    at the latest end of its work spans (:data:`WORK_KINDS`) in the step: a GPU task at
    its last device command's end, on the host clock. The latency of a ``wait`` span (on
    the task it names, its last covered one: the queue is in order) is its time after
    that task was done; of an ``idle`` span whose ``detail`` names another task (the one
    that released what the thread ran next), its time after that task was done. A task
    without work spans (recorded without device times) gives no latency.
    """
    done: dict[tuple[int, str], int] = {}
    for step, _, task, kind, _, end, _ in rows:
        if kind in WORK_KINDS:
            key = (step, task)
            if end > done.get(key, end - 1):
                done[key] = end
    out = []
    for i in waiting:
        step, _, task, kind, start, end, detail = rows[i]
        if kind == "wait":
            ready = done.get((step, task))
        elif kind == "idle" and detail and detail != task:
            ready = done.get((step, detail))
        else:
            ready = None
        out.append(max(0, end - max(start, ready)) if ready is not None else 0)
    return out
