"""What a GPU task may return (taskgraph.events), through both executors."""

import re

import numpy as np
import pytest
from executorgraphs import (
    N,
    worker_threads,
)

from profiles import Recorder
from taskgraph import (
    GPU_LANE_NAME,
    QUEUE_LANE_NAME,
    DataStore,
    SerialExecutor,
    TaskFailed,
    TaskGraph,
    ThreadedExecutor,
)

pytestmark = pytest.mark.timeout(60)


# -- what a GPU task returns --------------------------------------------------------------
SLOW_SOURCE = """
__kernel void slow_fill(__global float* a, const int n, const int iters) {
    int i = get_global_id(0);
    if (i >= n) return;
    float v = (float)i;
    for (int k = 0; k < iters; k++) v = sqrt(v * v + 1.0f) * 0.5f;  /* tens of ms */
    a[i] = v + (float)(i + 1);
}
"""
SLOW_ITERS = 2000


@pytest.fixture(scope="module")
def slow_fill(device):
    import pyopencl as cl

    return cl.Kernel(cl.Program(device.context, SLOW_SOURCE).build(), "slow_fill")


def slow_fill_reference(device, kernel):
    """What slow_fill writes, computed outside any executor with a blocking wait."""
    import pyopencl as cl

    out = np.zeros(N, np.float32)
    buf = cl.Buffer(device.context, cl.mem_flags.WRITE_ONLY, out.nbytes)
    kernel.set_args(buf, np.int32(N), np.int32(SLOW_ITERS))
    cl.enqueue_nd_range_kernel(device.queue, kernel, (N,), None).wait()
    cl.enqueue_copy(device.queue, out, buf).wait()
    return out


def forgetful_graph(kernel, seen, returns):
    """A GPU task that enqueues a slow kernel and returns ``returns(event)``, then a CPU
    task that copies what it sees."""
    import pyopencl as cl

    g = TaskGraph("forgetful")

    def fill(ctx):
        kernel.set_args(ctx.buffer("y"), np.int32(N), np.int32(SLOW_ITERS))
        return returns(cl.enqueue_nd_range_kernel(ctx.queue, kernel, (N,), None))

    g.add_task("fill", fill, "gpu", writes=["y"])
    g.add_task("read", lambda ctx: seen.append(ctx["y"].copy()), "cpu", reads=["y"])
    return g


def zero_copy_store(device):
    from taskgraph import policy_for

    s = DataStore({"y": np.zeros(N, np.float32)})
    s.attach(policy_for("shared", device))  # on PoCL: SVM, nothing inserted between the tasks
    return s


EXECUTORS = {
    "threaded": lambda device: ThreadedExecutor(1, device),
    "serial": lambda device: SerialExecutor(device),
}


@pytest.mark.timeout(30)
@pytest.mark.parametrize("executor", EXECUTORS)
@pytest.mark.parametrize(
    "returns", [lambda ev: None, lambda ev: [], lambda ev: [None]], ids=["None", "[]", "[None]"]
)
def test_a_gpu_task_that_returns_no_event_is_complete_before_its_cpu_reader(
    device, slow_fill, executor, returns
):
    expected_y = slow_fill_reference(device, slow_fill)
    seen = []
    EXECUTORS[executor](device).run(
        forgetful_graph(slow_fill, seen, returns), zero_copy_store(device), steps=2
    )
    assert len(seen) == 2
    for y in seen:
        assert y.tobytes() == expected_y.tobytes()


@pytest.mark.timeout(30)
@pytest.mark.parametrize("executor", EXECUTORS)
def test_a_gpu_task_may_return_one_labelled_pair(device, slow_fill, executor):
    seen = []
    rec = Recorder()
    ex = EXECUTORS[executor](device)
    ex.observer = rec
    g = forgetful_graph(slow_fill, seen, lambda ev: ("slow_fill", ev))
    ex.run(g, zero_copy_store(device), steps=1)
    assert seen[0].tobytes() == slow_fill_reference(device, slow_fill).tobytes()
    kernels = [e for e in rec.timeline().events if e.kind == "gpu_kernel"]
    assert [(e.task, e.detail) for e in kernels] == [("fill", "slow_fill")]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("executor", EXECUTORS)
def test_a_gpu_task_that_enqueues_nothing_runs_and_records_no_device_span(device, executor):
    rec = Recorder()
    ex = EXECUTORS[executor](device)
    ex.observer = rec
    g = TaskGraph("idle-gpu")
    g.add_task("nothing", lambda ctx: None, "gpu", writes=["y"])
    g.add_task("fill", lambda ctx: ctx["y"].fill(ctx.step + 1), "cpu", reads=["y"], writes=["y"])
    s = zero_copy_store(device)
    assert ex.run(g, s, steps=3) == 3
    assert (s["y"] == 3).all()
    queue_lane = rec.timeline().lanes.index(QUEUE_LANE_NAME)
    assert not [e for e in rec.timeline().events if e.lane == queue_lane]  # the marker is no work


BAD_RETURNS = {
    "int": (lambda ev: 5, r"returned int 5; expected an OpenCL event"),
    "str": (lambda ev: "done", r"returned str 'done'; expected an OpenCL event"),
    "list item": (lambda ev: [ev, 3.5], r"returned a list whose item 1 is float 3\.5"),
    "pair of str": (lambda ev: [("k", "e")], r"returned a list whose item 0 is tuple \('k', 'e'\)"),
    "dict": (lambda ev: {"k": ev}, r"returned dict \{'k': <"),
}


@pytest.mark.timeout(30)
@pytest.mark.parametrize("executor", EXECUTORS)
@pytest.mark.parametrize("bad", BAD_RETURNS)
def test_a_gpu_task_that_returns_something_else_fails_by_name(device, slow_fill, executor, bad):
    returns, message = BAD_RETURNS[bad]
    lane = GPU_LANE_NAME if executor == "threaded" else "serial"
    seen = []
    with pytest.raises(TaskFailed, match=rf"task 'fill' failed at step 0 on {lane}") as info:
        EXECUTORS[executor](device).run(
            forgetful_graph(slow_fill, seen, returns), zero_copy_store(device), steps=3
        )
    cause = info.value.__cause__
    assert isinstance(cause, TypeError)
    assert re.search(r"GPU task 'fill' " + message, str(cause)), str(cause)
    assert "pair" in str(cause) and "None" in str(cause)  # what would be accepted
    assert seen == []  # the reader never ran on unfinished data
    assert not worker_threads()


@pytest.mark.timeout(30)
def test_a_cpu_task_may_return_anything(device):
    g = TaskGraph("cpu-returns")
    g.add_task("a", lambda ctx: 5, "cpu", writes=["y"])
    g.add_task("b", lambda ctx: object(), "cpu", reads=["y"])
    for ex in EXECUTORS.values():
        assert ex(device).run(g, zero_copy_store(device), steps=2) == 2


def test_profile_times_are_the_events_profiling_start_and_end(device):
    import pyopencl as cl

    from taskgraph.events import profile_times

    buf = cl.Buffer(device.context, cl.mem_flags.READ_WRITE, 1024)
    event = cl.enqueue_fill_buffer(device.queue, buf, np.int32(0), 0, 1024)
    event.wait()
    start, end = profile_times(event)
    assert (start, end) == (event.profile.start, event.profile.end) and end >= start
    user = cl.UserEvent(device.context)
    user.set_status(cl.command_execution_status.COMPLETE)
    with pytest.raises(cl.Error):  # a user event has no profiling information
        profile_times(user)
