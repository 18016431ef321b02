"""Kinds of span, what counts as work, busy time and device activity, and what an idle
or wait span waited for: the one definition that the timeline statistics
(:mod:`profiles.stats`) and the run's aggregates (:mod:`profiles.aggregate`) share."""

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
