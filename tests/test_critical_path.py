"""The complete critical path (profiles.critical_path.complete_critical_path) on hand-built steps
with known answers."""

import pytest

from profiles import Event, Timeline
from profiles.critical_path import complete_critical_path, path_frequency
from profiles.run import RunDescription

MS = 1_000_000
LANES = ["gpu-control", "cpu-worker-0", "cpu-worker-1", "opencl-queue"]


def timeline(spans, edges, step_ms=10.0, steps=1) -> Timeline:
    events, bounds = [], []
    for k in range(steps):
        t0 = k * 100 * MS
        bounds.append((k, t0, t0 + int(step_ms * MS)))
        for lane, task, kind, start, end in spans:
            events.append(
                Event(k, LANES.index(lane), task, kind, t0 + int(start * MS), t0 + int(end * MS))
            )
    events.sort(key=lambda e: (e.start_ns, e.lane))
    return Timeline(LANES, events, bounds, run=RunDescription.from_meta({"edges": edges}))


def causes(path):
    return [(x["cause"], x["start_ms"], x["end_ms"]) for x in path["links"]]


def test_queue_wait_wake_ups_and_tail():
    # g1 and g2 are dispatched back to back; g2's kernel waits behind g1's on the queue.
    # c (on a worker) needs g2, whose kernel ended at 6, and starts at 6.75: a worker
    # wake-up of 0.75 ms. The step ends 1 ms after c.
    spans = [
        ("gpu-control", "g1", "dispatch", 0, 1),
        ("gpu-control", "g2", "dispatch", 1, 2),
        ("gpu-control", "g2", "wait", 2, 6.5),
        ("opencl-queue", "g1", "gpu_kernel", 1, 4),
        ("opencl-queue", "g2", "gpu_kernel", 4, 6),
        ("cpu-worker-0", "c", "cpu", 6.75, 9),
    ]
    tl = timeline(spans, [["g2", "c"]])
    path = complete_critical_path(tl, 0)
    assert [(s["task"], s["kind"]) for s in path["spans"]] == [
        ("g1", "dispatch"),
        ("g1", "gpu_kernel"),
        ("g2", "gpu_kernel"),
        ("c", "cpu"),
    ]
    assert causes(path) == [
        ("worker wake-up", pytest.approx(6.0), pytest.approx(6.75)),
        ("tail", pytest.approx(9.0), pytest.approx(10.0)),
    ]
    # g2's kernel was held by g1's on the in-order queue (ended at 4) rather than its
    # own dispatch (ended at 2): the walk went through g1's kernel
    assert sum(path["ms_by_cause"].values()) == pytest.approx(10.0)


def test_a_control_thread_wake_up_is_on_the_path():
    # The step ends when the control thread returns from its wait on g, 2 ms after g's
    # kernel ended; the kernel started 0.5 ms after its dispatch (launch).
    spans = [
        ("gpu-control", "g", "dispatch", 0, 1),
        ("gpu-control", "g", "wait", 1, 7),
        ("opencl-queue", "g", "gpu_kernel", 1.5, 5),
    ]
    path = complete_critical_path(timeline(spans, []), 0)
    assert [s["kind"] for s in path["spans"]] == ["dispatch", "gpu_kernel"]
    assert causes(path) == [
        ("launch", pytest.approx(1.0), pytest.approx(1.5)),
        ("control-thread wake-up", pytest.approx(5.0), pytest.approx(7.0)),
        ("tail", pytest.approx(7.0), pytest.approx(10.0)),
    ]


def test_data_edges_across_workers_and_the_step_start():
    # b waits for a on the other worker; x on b's worker ended earlier and does not
    # hold b. a starts 1 ms into the step.
    spans = [
        ("cpu-worker-0", "a", "cpu", 1, 4),
        ("cpu-worker-1", "x", "cpu", 0, 2),
        ("cpu-worker-1", "b", "cpu", 4.5, 10),
    ]
    tl = timeline(spans, [["a", "b"]], steps=3)
    path = complete_critical_path(tl, 1)
    assert [s["task"] for s in path["spans"]] == ["a", "b"]
    assert causes(path) == [
        ("step start", pytest.approx(0.0), pytest.approx(1.0)),
        ("worker wake-up", pytest.approx(4.0), pytest.approx(4.5)),
    ]
    assert path["ms_by_cause"]["work"] == pytest.approx(8.5)
    assert path_frequency(tl) == {"a": 1.0, "b": 1.0}


def test_a_missing_step_names_the_ranges():
    tl = timeline([("cpu-worker-0", "a", "cpu", 0, 1)], [], steps=30)
    with pytest.raises(ValueError, match=r"step 99 .*steps 0-29\)$"):
        complete_critical_path(tl, 99)
