"""The threaded executor's threads: workers the system refuses, more workers than cores,
and stopping at a step boundary (with the serial executor alongside)."""

import threading
import time

import numpy as np
import pytest
from executorgraphs import (
    build_kernels,
    counting_graph,
    handles,
    mixed_graph,
    store,
    worker_threads,
)

from profiles import Recorder
from taskgraph import (
    AfterStep,
    DataStore,
    GraphError,
    SerialExecutor,
    TaskGraph,
    ThreadedExecutor,
)

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def kernels(device):
    return build_kernels(device)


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
    assert rec.timeline().error is not None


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
    assert rec.timeline().error is None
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


# -- how a GPU task's completion releases its CPU successors -----------------------------
def test_release_and_wait_first_are_checked():
    with pytest.raises(
        GraphError, match="release must be one of callback, waiter, wait, got .poll."
    ):
        ThreadedExecutor(1, release="poll")
    with pytest.raises(GraphError, match="wait_first must be True or False, got 1"):
        ThreadedExecutor(1, wait_first=1)
    assert ThreadedExecutor(1).release == "wait"


HOLD_S = 0.3  # how long the second dispatch keeps the control thread busy


def release_graph(calls=None):
    """gA (GPU, a marker) feeds the CPU task c; gB, ready at the start too and dispatched
    after gA, keeps the control thread busy for HOLD_S in its dispatch."""

    def hold(ctx):
        time.sleep(HOLD_S)

    def c(ctx):
        if calls is not None:
            calls.append(ctx.step)
        ctx["s"][0] += ctx["a"][0] + 1.0

    g = TaskGraph("release")
    g.add_task("gA", lambda ctx: None, "gpu", writes=["a"], cost_hint=1e-4)
    g.add_task("gB", hold, "gpu", writes=["b"], cost_hint=1e-4)
    g.add_task("c", c, "cpu", reads=["a"], writes=["s"], cost_hint=1.0)
    return g


def release_store():
    return DataStore({n: np.zeros(1) for n in ("a", "b", "s")})


def spans_of(rec, step, lane, task, kind):
    return [
        e
        for e in rec.timeline().events
        if e.step == step and e.lane == lane and e.task == task and e.kind == kind
    ]


@pytest.mark.slow
@pytest.mark.timeout(60)
@pytest.mark.parametrize("release", ["callback", "waiter", "wait"])
def test_a_callback_releases_cpu_work_while_the_control_thread_dispatches(device, release):
    rec, calls = Recorder(), []
    ex = ThreadedExecutor(1, device, rec, release=release)
    data = release_store()
    assert ex.run(release_graph(calls), data, steps=2) == 2
    assert calls == [0, 1] and data["s"][0] == 2.0  # each step ran c once
    tl = rec.timeline()
    worker = tl.lanes.index("cpu-worker-0")
    for step in (0, 1):
        (held,) = spans_of(rec, step, 0, "gB", "dispatch")
        (ran,) = spans_of(rec, step, worker, "c", "cpu")
        # The callback hands c over while gB's dispatch holds the control thread; the wait
        # only after it.
        assert (ran.start_ns < held.end_ns) is (release != "wait"), step
        # The worker's idle time before c names gA, and the control thread still waits on
        # gA (returning at once when the callback came first): the recording is unchanged.
        idle = spans_of(rec, step, worker, "c", "idle")
        assert [e.detail for e in idle] == ["gA"], step
        assert [e.detail for e in spans_of(rec, step, 0, "gA", "wait")] == ["gA"], step
    assert not worker_threads()
    assert not [t for t in threading.enumerate() if t.name == "gpu-waiter"]


@pytest.mark.timeout(60)
def test_wait_first_waits_on_what_a_cpu_task_needs_before_dispatching(device):
    order = []

    class Order(Recorder):
        def on_span(self, lane, step, task, kind, start_ns, end_ns, detail=""):
            if lane == 0 and kind.value in ("dispatch", "wait"):
                order.append((step, kind.value, task))
            super().on_span(lane, step, task, kind, start_ns, end_ns, detail)

    g = TaskGraph("first")
    g.add_task("gA", lambda ctx: None, "gpu", writes=["a"], cost_hint=1e-4)
    g.add_task("gB", lambda ctx: None, "gpu", writes=["b"], cost_hint=1e-4)
    g.add_task("c", lambda ctx: None, "cpu", reads=["a"], writes=["s"], cost_hint=1.0)
    for wait_first, expected in [
        (False, ["dispatch gA", "dispatch gB", "wait gA", "wait gB"]),
        (True, ["dispatch gA", "wait gA", "dispatch gB", "wait gB"]),
    ]:
        order.clear()
        ThreadedExecutor(1, device, Order(), wait_first=wait_first).run(g, release_store(), 2)
        for step in (0, 1):
            assert [f"{k} {t}" for s, k, t in order if s == step] == expected, wait_first


@pytest.mark.timeout(60)
@pytest.mark.parametrize("release", ["callback", "waiter"])
def test_an_exception_in_a_completion_callback_fails_the_run_naming_the_task(
    device, monkeypatch, release
):
    from taskgraph import TaskFailed, scheduler

    real = scheduler.StepState.completed

    def completed(self, name):
        # pyopencl runs the callback on a thread of its own (not a Python-started one).
        thread = threading.current_thread()
        if name == "gA" and (
            isinstance(thread, threading._DummyThread) or thread.name == "gpu-waiter"
        ):
            raise RuntimeError("callback broke")
        return real(self, name)

    monkeypatch.setattr(scheduler.StepState, "completed", completed)
    g = TaskGraph("fails")
    g.add_task("gA", lambda ctx: None, "gpu", writes=["a"])
    g.add_task("c", lambda ctx: None, "cpu", reads=["a"], writes=["s"])
    rec = Recorder()
    with pytest.raises(TaskFailed) as info:
        ThreadedExecutor(1, device, rec, release=release).run(g, release_store(), steps=50)
    assert (info.value.task, info.value.lane) == ("gA", "gpu-control")
    assert isinstance(info.value.__cause__, RuntimeError)
    assert "callback broke" in str(info.value)
    assert rec.timeline().error is not None
    assert not worker_threads()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("release", ["callback", "waiter", "wait"])
def test_a_failing_cpu_task_with_callbacks_due_stops_the_run(device, kernels, release):
    from taskgraph import TaskFailed

    g = mixed_graph(kernels)

    def boom(ctx):
        if ctx.step == 3:
            raise ValueError("boom")

    g.add_task("boom", boom, "cpu", reads=["x"])
    with pytest.raises(TaskFailed, match="task 'boom' failed at step 3"):
        ThreadedExecutor(2, device, release=release).run(g, store(device), steps=20)
    assert not worker_threads()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("release", ["callback", "waiter", "wait"])
def test_every_release_give_the_same_results(device, kernels, release):
    s = store(device)
    assert ThreadedExecutor(2, device, release=release).run(mixed_graph(kernels), s, 6) == 6
    reference = fresh_run("serial", device, kernels, 6)
    for name in ("x", "y"):
        assert s.read(name).tobytes() == reference.read(name).tobytes()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("release, wait_first", [("callback", True), ("wait", False)])
def test_the_run_record_says_how_gpu_results_were_released(device, kernels, release, wait_first):
    rec = Recorder()
    ex = ThreadedExecutor(2, device, rec, release=release, wait_first=wait_first)
    ex.run(mixed_graph(kernels), store(device), 2)
    run = rec.timeline().run
    assert (run.release, run.wait_first) == (release, wait_first) and run.extra == {}


@pytest.mark.timeout(30)
def test_a_refused_waiter_thread_stops_the_run_before_any_step(device, monkeypatch):
    from taskgraph import ExecutorError

    real_start = threading.Thread.start

    def start(thread):
        if thread.name == "gpu-waiter":
            raise RuntimeError("can't start new thread")
        real_start(thread)

    monkeypatch.setattr(threading.Thread, "start", start)
    calls = []
    with pytest.raises(ExecutorError, match=r"refused the gpu-waiter thread \(can't start"):
        ThreadedExecutor(1, device, release="waiter").run(release_graph(calls), release_store())
    monkeypatch.undo()
    assert calls == [] and not worker_threads()
