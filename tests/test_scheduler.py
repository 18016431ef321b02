"""The executors: placement, overlap, priorities, failures, and serial/threaded equality."""

import re
import threading
import time

import numpy as np
import pytest

from profiles import Recorder
from taskgraph import (
    GPU_LANE_NAME,
    QUEUE_LANE_NAME,
    AfterStep,
    DataStore,
    GraphError,
    SerialExecutor,
    SharedPolicy,
    TaskFailed,
    TaskGraph,
    ThreadedExecutor,
)

pytestmark = pytest.mark.timeout(60)

SOURCE = """
__kernel void add_one(__global float* a, const int n) {
    int i = get_global_id(0); if (i < n) a[i] += 1.0f;
}
__kernel void times_two(__global float* a, const int n) {
    int i = get_global_id(0); if (i < n) a[i] *= 2.0f;
}
"""
N = 4096


@pytest.fixture(scope="module")
def kernels(device):
    import pyopencl as cl

    prg = cl.Program(device.context, SOURCE).build()
    return {name: cl.Kernel(prg, name) for name in ("add_one", "times_two")}


def gpu_task(kernel, handle):
    import pyopencl as cl

    def run(ctx):
        kernel.set_args(ctx.buffer(handle), np.int32(N))
        return cl.enqueue_nd_range_kernel(ctx.queue, kernel, (N,), None)

    return run


def mixed_graph(kernels, threads_seen=None):
    """a (gpu) -> b (cpu, two halves) -> c (gpu) -> d (cpu): every kind of hand-over."""
    g = TaskGraph("mixed")

    def note(ctx):
        if threads_seen is not None:
            threads_seen.append((ctx.task, threading.current_thread().name))

    def gpu(kernel, handle):
        inner = gpu_task(kernel, handle)

        def run(ctx):
            note(ctx)
            return inner(ctx)

        return run

    g.add_task("a", gpu(kernels["add_one"], "x"), "gpu", reads=["x"], writes=["x"])
    for h in range(2):

        def half(ctx, h=h):
            note(ctx)
            lo, hi = h * N // 2, (h + 1) * N // 2
            ctx["y"][lo:hi] = np.sqrt(ctx["x"][lo:hi]) + ctx.step

        g.add_task(f"b{h}", half, "cpu", reads=[f"x[{h}/2]"], writes=[f"y[{h}/2]"])
    g.add_task("c", gpu(kernels["times_two"], "y"), "gpu", reads=["y"], writes=["y"])

    def d(ctx):
        note(ctx)
        ctx["x"][:] = ctx["y"] * 0.25

    g.add_task("d", d, "cpu", reads=["y"], writes=["x"])
    return g


def store(device):
    s = DataStore({"x": np.linspace(0, 1, N, dtype=np.float32), "y": np.zeros(N, np.float32)})
    s.attach(SharedPolicy(device))
    return s


def expected(steps):
    x = np.linspace(0, 1, N, dtype=np.float32)
    for step in range(steps):
        x = x + np.float32(1)
        y = (np.sqrt(x) + np.float32(step)).astype(np.float32) * np.float32(2)
        x = (y * np.float32(0.25)).astype(np.float32)
    return x, y


def handles(*names):
    """A store holding one small array under each name: for graphs whose tasks only
    order themselves through their handles."""
    return DataStore({name: np.zeros(1) for name in names})


def worker_threads():
    return [t for t in threading.enumerate() if t.name.startswith("cpu-worker")]


def test_threaded_results_are_correct_and_tasks_run_where_they_belong(device, kernels):
    seen = []
    s = store(device)
    rec = Recorder()
    ThreadedExecutor(2, device, rec).run(mixed_graph(kernels, seen), s, steps=4)
    x, y = expected(4)
    np.testing.assert_array_equal(s["x"], x)
    np.testing.assert_array_equal(s["y"], y)
    for task, thread in seen:
        assert (thread == threading.main_thread().name) == (task in "ac"), (task, thread)
    tl = rec.timeline()
    lanes = tl.lanes
    assert lanes == [GPU_LANE_NAME, "cpu-worker-0", "cpu-worker-1", QUEUE_LANE_NAME]
    for e in tl.events:
        lane = lanes[e.lane]
        if e.kind == "cpu":
            assert lane.startswith("cpu-worker") and e.task in ("b0", "b1", "d")
        elif e.kind in ("dispatch", "wait", "map"):
            assert lane in (GPU_LANE_NAME, QUEUE_LANE_NAME)
            assert e.task in ("a", "c") or e.task.startswith(("map:", "unmap:"))
        elif e.kind == "gpu_kernel":
            assert lane == QUEUE_LANE_NAME and e.task in ("a", "c")
    kernels_per_step = [sum(e.kind == "gpu_kernel" for e in tl.of_step(s)) for s in range(4)]
    assert kernels_per_step == [2, 2, 2, 2]
    assert [s for s, _, _ in tl.steps] == [0, 1, 2, 3]
    assert not worker_threads()


def test_serial_and_threaded_give_identical_results(device, kernels):
    a, b = store(device), store(device)
    ThreadedExecutor(2, device).run(mixed_graph(kernels), a, steps=5)
    SerialExecutor(device).run(mixed_graph(kernels), b, steps=5)
    for name in ("x", "y"):
        assert a[name].tobytes() == b[name].tobytes()


def test_independent_cpu_tasks_overlap_on_two_workers():
    # Each task waits for the other at a barrier: they can only both finish by running
    # at the same time (run one after the other, the barrier breaks after 30 s).
    meet = threading.Barrier(2, timeout=30)
    g = TaskGraph("meeting")
    for i in range(2):
        g.add_task(f"s{i}", lambda ctx: meet.wait(), "cpu", writes=[f"out{i}"])
    rec = Recorder()
    ThreadedExecutor(2, observer=rec).run(g, handles("out0", "out1"), steps=1)
    spans = [e for e in rec.timeline().events if e.kind == "cpu"]
    assert {e.lane for e in spans} == {1, 2}
    (a, b) = spans
    assert max(a.start_ns, b.start_ns) < min(a.end_ns, b.end_ns)


def test_ready_cpu_tasks_are_taken_by_longest_remaining_path():
    order = []
    g = TaskGraph("prio")

    def rec_task(name):
        return lambda ctx: order.append((ctx.step, name))

    g.add_task("short", rec_task("short"), "cpu", writes=["p"], cost_hint=1e-3)
    g.add_task("long", rec_task("long"), "cpu", writes=["q"], cost_hint=1e-3)
    g.add_task("tail", rec_task("tail"), "cpu", reads=["q"], writes=["r"], cost_hint=5e-3)
    ThreadedExecutor(1).run(g, handles("p", "q", "r"), steps=1)
    assert order[0] == (0, "long")


def test_measured_durations_replace_hints():
    order = []
    g = TaskGraph("learn")
    g.add_task(
        "slow",
        lambda ctx: (order.append("slow"), time.sleep(0.02)),
        "cpu",
        writes=["a"],
        cost_hint=1e-6,
    )
    g.add_task("fast", lambda ctx: order.append("fast"), "cpu", writes=["b"], cost_hint=1e-3)
    measured = {}
    ex = ThreadedExecutor(
        1, observer=AfterStep(lambda s: measured.setdefault(s, dict(ex.durations)))
    )
    ex.run(g, handles("a", "b"), steps=2)
    assert order[:2] == ["fast", "slow"]  # by hints: fast looks longer
    # by step 0's measurements, whatever the machine made of them (slow, usually)
    assert order[2:] == sorted(order[:2], key=lambda t: -measured[0][t])


def test_control_thread_waits_only_where_a_cpu_task_needs_the_gpu(device, kernels):
    g = TaskGraph("gpu-chain")
    for i in range(3):
        g.add_task(f"k{i}", gpu_task(kernels["add_one"], "x"), "gpu", reads=["x"], writes=["x"])
    g.add_task("read", lambda ctx: float(ctx["x"][0]), "cpu", reads=["x"])
    rec = Recorder()
    ThreadedExecutor(1, device, rec).run(g, store(device), steps=3)
    tl = rec.timeline()
    for step in range(3):
        waits = [e for e in tl.of_step(step) if e.kind == "wait"]
        # one wait, on the map the CPU task needs, which covers the three kernels
        assert [w.task for w in waits] == ["map:x"], waits
        assert waits[0].detail == "unmap:x,k0,k1,k2,map:x"


def fail_at(step_to_fail, exc=None):
    def fn(ctx):
        if ctx.step == step_to_fail:
            raise exc if exc is not None else RuntimeError("boom")

    return fn


def test_cpu_failure_stops_everything_and_names_task_and_step(device, kernels):
    g = mixed_graph(kernels)
    g.add_task("bad", fail_at(2), "cpu", reads=["x"], writes=["z"])
    rec = Recorder()
    s = store(device)
    s.add("z", np.zeros(1))
    with pytest.raises(TaskFailed, match=r"task 'bad' failed at step 2 on cpu-worker-\d") as info:
        ThreadedExecutor(2, device, rec).run(g, s, steps=10)
    assert isinstance(info.value.__cause__, RuntimeError)
    assert info.value.task == "bad" and info.value.step == 2
    assert not worker_threads()
    tl = rec.timeline()  # what was recorded before the failure is kept
    assert [s for s, _, _ in tl.steps] == [0, 1]
    assert "error" in tl.meta


def test_gpu_failure_stops_everything(device, kernels):
    g = mixed_graph(kernels)

    def bad_enqueue(ctx):
        if ctx.step == 1:
            kernels["add_one"].set_args(ctx.buffer("x"))  # missing argument: OpenCL refuses
        return gpu_task(kernels["add_one"], "x")(ctx)

    g.add_task("bad_gpu", bad_enqueue, "gpu", reads=["x"], writes=["x"])
    with pytest.raises(TaskFailed, match=r"task 'bad_gpu' failed at step 1 on gpu-control"):
        ThreadedExecutor(2, device).run(g, store(device), steps=5)
    assert not worker_threads()


@pytest.mark.filterwarnings("ignore::taskgraph.OversubscriptionWarning")
@pytest.mark.timeout(30)  # the bound: joining must not hang
def test_failure_while_other_workers_are_busy_joins_in_bounded_time():
    started = []
    g = TaskGraph("busy")
    g.add_task("slow", lambda ctx: (started.append(ctx.step), time.sleep(0.3)), "cpu", writes=["a"])
    g.add_task("boom", fail_at(0, ValueError("bad value")), "cpu", writes=["b"])
    g.add_task("never", lambda ctx: None, "cpu", reads=["a", "b"])
    with pytest.raises(TaskFailed, match="'boom' failed at step 0") as info:
        ThreadedExecutor(3).run(g, handles("a", "b"), steps=3)
    assert started in ([], [0])  # no step after the failure started
    assert isinstance(info.value.__cause__, ValueError)
    assert not worker_threads()


def test_serial_failure_names_task_and_step():
    g = TaskGraph("s")
    g.add_task("bad", fail_at(1), "cpu", writes=["a"])
    with pytest.raises(TaskFailed, match="'bad' failed at step 1 on serial"):
        SerialExecutor().run(g, handles("a"), steps=3)


def test_step_hook_failure_stops_the_run():
    g = TaskGraph("h")
    g.add_task("a", lambda ctx: None, "cpu", writes=["a"])

    def hook(step):
        if step == 1:
            raise KeyError("hook")

    with pytest.raises(KeyError, match="hook"):
        ThreadedExecutor(2, observer=AfterStep(hook)).run(g, handles("a"), steps=4)
    assert not worker_threads()


def test_gpu_tasks_need_a_device():
    g = TaskGraph("needs-gpu")
    g.add_task("k", lambda ctx: None, "gpu", writes=["x"])
    with pytest.raises(GraphError, match=r"GPU tasks \(k\) but the executor was given no"):
        ThreadedExecutor(1).run(g, handles("x"))


def test_bad_arguments_are_named():
    with pytest.raises(GraphError, match="cpu_workers must be a positive integer, got 0"):
        ThreadedExecutor(0)
    g = TaskGraph()
    g.add_task("a", lambda ctx: None, "cpu", reads=["missing"])
    with pytest.raises(GraphError, match="reads handle 'missing'"):
        ThreadedExecutor(1).run(g, DataStore())
    with pytest.raises(GraphError, match="steps must be a non-negative integer"):
        ThreadedExecutor(1).run(TaskGraph(), DataStore(), steps=-1)


def test_graph_without_gpu_tasks_runs_without_a_device():
    g = TaskGraph("cpu-only")
    g.add_task("fill", lambda ctx: ctx["v"].fill(ctx.step), "cpu", writes=["v"])
    s = DataStore({"v": np.zeros(3)})
    ThreadedExecutor(2).run(g, s, steps=3)
    assert s["v"].tolist() == [2.0, 2.0, 2.0]


# -- double buffering ---------------------------------------------------------------------
def counting_graph():
    """A CPU task writes x_next = x + 1; x and x_next swap after every step."""
    g = TaskGraph("count")

    def advance(ctx):
        ctx["x_next"][:] = ctx["x"] + 1

    g.add_task("advance", advance, "cpu", reads=["x"], writes=["x_next"])
    g.swap_after_step("x", "x_next")
    return g


@pytest.mark.parametrize("executor", [ThreadedExecutor(1), SerialExecutor()])
def test_swapped_handles_carry_each_steps_result_to_the_next(executor):
    data = DataStore({"x": np.zeros(3), "x_next": np.zeros(3)})
    seen = []
    executor.observer = AfterStep(lambda s: seen.append(data["x"][0]))
    executor.run(counting_graph(), data, steps=5)
    assert seen == [1, 2, 3, 4, 5]  # step hooks see the step's result under the name x
    assert (data["x"] == 5).all() and (data["x_next"] == 4).all()


def test_swapped_handles_must_match():
    data = DataStore({"x": np.zeros(3), "x_next": np.zeros(4)})
    with pytest.raises(GraphError, match="'x'.*'x_next'.*cannot swap"):
        ThreadedExecutor(1).run(counting_graph(), data, steps=1)
    with pytest.raises(GraphError, match="writes handle 'x_next', which the data store does not"):
        ThreadedExecutor(1).run(counting_graph(), DataStore({"x": np.zeros(3)}), steps=1)
    g = counting_graph()
    g.swap_after_step("spare", "other")  # no task touches them: only the swap check sees them
    with pytest.raises(GraphError, match="swapped handle 'spare' is not in the data store"):
        ThreadedExecutor(1).run(g, DataStore({"x": np.zeros(3), "x_next": np.zeros(3)}), steps=1)


def test_plan_priorities_equal_the_graphs_longest_remaining_paths():
    import random

    from taskgraph.scheduler import Plan

    rng = random.Random(3)
    g = TaskGraph("random")
    for i in range(30):
        reads = [f"h{j}" for j in rng.sample(range(12), 2)]
        g.add_task(f"t{i}", lambda ctx: None, "cpu", reads=reads, writes=[f"h{i % 12}"])
    plan = Plan(g)
    durations = {f"t{i}": rng.uniform(0, 1e-3) for i in range(0, 30, 2)}  # half measured
    assert plan.priorities(durations) == g.priorities(durations, dag=plan.dag)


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
    from taskgraph import shared_policy

    s = DataStore({"y": np.zeros(N, np.float32)})
    s.attach(shared_policy(device))  # on PoCL: SVM, nothing inserted between the tasks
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


# -- handles the store does not hold ------------------------------------------------------
@pytest.mark.timeout(30)
@pytest.mark.parametrize("executor", [ThreadedExecutor(1), SerialExecutor()])
@pytest.mark.parametrize(
    "reads, writes, message",
    [
        ([], ["ghost"], "task 'w' writes handle 'ghost', which the data store does not hold"),
        (["ghost[1/2]"], [], r"task 'w' reads handle 'ghost\[1/2\]', which the data store"),
    ],
)
def test_a_handle_missing_from_the_store_is_refused_before_any_task_runs(
    executor, reads, writes, message
):
    ran = []
    g = TaskGraph("ghostly")
    g.add_task("first", lambda ctx: ran.append("first"), "cpu", writes=["x"])
    g.add_task("w", lambda ctx: ran.append("w"), "cpu", reads=["x", *reads], writes=writes)
    with pytest.raises(GraphError, match=message + r".*\(it holds x\)"):
        executor.run(g, handles("x"), steps=1)
    assert ran == []


# -- worker threads the system refuses ----------------------------------------------------
@pytest.mark.timeout(30)
@pytest.mark.filterwarnings("ignore::taskgraph.OversubscriptionWarning")
@pytest.mark.parametrize("refuse_after", [0, 3])
def test_workers_that_cannot_start_leave_no_thread_running(monkeypatch, refuse_after):
    from taskgraph import ExecutorError

    real_start = threading.Thread.start
    started = []

    def start(thread):
        if thread.name.startswith("cpu-worker"):
            if len(started) >= refuse_after:
                raise RuntimeError("can't start new thread")
            started.append(thread.name)
        real_start(thread)

    ran = []
    g = TaskGraph("many")
    g.add_task("a", lambda ctx: ran.append(ctx.step), "cpu", writes=["a"])
    rec = Recorder()
    monkeypatch.setattr(threading.Thread, "start", start)
    with pytest.raises(ExecutorError) as info:
        ThreadedExecutor(8, observer=rec).run(g, handles("a"), steps=2)
    monkeypatch.undo()
    assert str(info.value).startswith(
        f"started {refuse_after} of 8 CPU worker threads, then the system refused another "
        "(can't start new thread); the started ones were stopped"
    )
    assert isinstance(info.value, GraphError)  # the CLI's one-line errors
    assert isinstance(info.value.__cause__, RuntimeError)
    assert not worker_threads()
    assert ran == []
    assert "error" in rec.timeline().meta


def test_more_workers_than_cores_warn_once_in_one_line(monkeypatch):
    import warnings

    from taskgraph import OversubscriptionWarning, threaded

    monkeypatch.setattr(threaded, "available_cores", lambda: 2)
    with pytest.warns(OversubscriptionWarning) as caught:
        ex = ThreadedExecutor(5)
    assert [str(w.message) for w in caught] == ["5 CPU workers on 2 cores: they will share cores"]
    assert issubclass(OversubscriptionWarning, UserWarning)  # shown by default
    assert ex.run(counting_graph(), DataStore({"x": np.zeros(3), "x_next": np.zeros(3)})) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ThreadedExecutor(2)


def test_available_cores_are_this_process_cores():
    import os

    from taskgraph import available_cores

    assert available_cores() == len(os.sched_getaffinity(0))


# -- stopping at a step boundary ----------------------------------------------------------
def fresh_run(executor_kind, device, kernels, steps):
    s = store(device)
    ex = ThreadedExecutor(2, device) if executor_kind == "threaded" else SerialExecutor(device)
    assert ex.run(mixed_graph(kernels), s, steps=steps) == steps
    return s


@pytest.mark.timeout(60)
@pytest.mark.parametrize("executor_kind", ["threaded", "serial"])
def test_stop_set_by_the_step_hook_ends_the_run_after_that_step(device, kernels, executor_kind):
    stop = threading.Event()
    hooked = []

    def hook(step):
        hooked.append(step)
        if step == 2:
            stop.set()

    s = store(device)
    rec = Recorder()
    observers = [rec, AfterStep(hook)]
    if executor_kind == "threaded":
        ex = ThreadedExecutor(2, device, observers)
    else:
        ex = SerialExecutor(device, observers)
    assert ex.run(mixed_graph(kernels), s, steps=10, stop=stop) == 3
    assert hooked == [0, 1, 2]
    assert [step for step, _, _ in rec.timeline().steps] == [0, 1, 2]
    assert "error" not in rec.timeline().meta
    assert not worker_threads()
    reference = fresh_run(executor_kind, device, kernels, 3)
    for name in ("x", "y"):
        assert s.read(name).tobytes() == reference.read(name).tobytes()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("executor_kind", ["threaded", "serial"])
def test_stop_set_from_another_thread_mid_step_finishes_that_step(device, kernels, executor_kind):
    stop, reached = threading.Event(), threading.Event()
    g = mixed_graph(kernels)

    def mark(ctx):
        if ctx.step == 4:
            reached.set()
            time.sleep(0.05)  # the stop arrives while this step is in flight

    g.add_task("mark", mark, "cpu", reads=["x"])
    setter = threading.Thread(target=lambda: reached.wait(30) and stop.set(), name="setter")
    setter.start()
    s = store(device)
    ex = ThreadedExecutor(2, device) if executor_kind == "threaded" else SerialExecutor(device)
    done = ex.run(g, s, steps=50, stop=stop)
    setter.join(5)
    assert stop.is_set() and 5 <= done < 50
    assert not worker_threads()
    reference = fresh_run(executor_kind, device, kernels, done)
    for name in ("x", "y"):
        assert s.read(name).tobytes() == reference.read(name).tobytes()


@pytest.mark.timeout(30)
@pytest.mark.parametrize("executor", [ThreadedExecutor(1), SerialExecutor()])
def test_stop_set_before_the_run_runs_no_step(executor):
    stop = threading.Event()
    stop.set()
    data = DataStore({"x": np.zeros(3), "x_next": np.zeros(3)})
    assert executor.run(counting_graph(), data, steps=5, stop=stop) == 0
    assert (data["x"] == 0).all()
    assert not worker_threads()


@pytest.mark.parametrize("executor", [ThreadedExecutor(1), SerialExecutor()])
def test_stop_must_be_an_event(executor):
    with pytest.raises(GraphError, match="stop must be a threading.Event or None, got True"):
        executor.run(counting_graph(), DataStore(), steps=1, stop=True)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("executor", [ThreadedExecutor(2), SerialExecutor()])
def test_stop_set_by_a_signal_handler_ends_the_run_cleanly(executor):
    import os
    import signal

    stop, reached = threading.Event(), threading.Event()
    g = counting_graph()

    def slow(ctx):
        if ctx.step == 3:
            reached.set()
        time.sleep(0.002)

    g.add_task("slow", slow, "cpu", reads=["x"])
    kill = threading.Thread(
        target=lambda: reached.wait(20) and os.kill(os.getpid(), signal.SIGINT), name="kill"
    )
    previous = signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
    try:
        kill.start()
        data = DataStore({"x": np.zeros(3), "x_next": np.zeros(3)})
        done = executor.run(g, data, steps=100_000, stop=stop)
    finally:
        signal.signal(signal.SIGINT, previous)
        kill.join(5)
    assert stop.is_set() and 4 <= done < 100_000
    assert (data["x"] == done).all()  # every completed step, and only those
    assert not worker_threads()
