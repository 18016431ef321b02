"""The scheduling core through its executors: placement, overlap, priorities, failures,
double buffering, and serial/threaded equality."""

import threading
import time

import numpy as np
import pytest
from executorgraphs import (
    build_kernels,
    counting_graph,
    expected,
    gpu_task,
    handles,
    mixed_graph,
    store,
    worker_threads,
)

from profiles import Recorder
from taskgraph import (
    GPU_LANE_NAME,
    QUEUE_LANE_NAME,
    AfterStep,
    DataStore,
    GraphError,
    SerialExecutor,
    TaskFailed,
    TaskGraph,
    ThreadedExecutor,
)

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def kernels(device):
    return build_kernels(device)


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
    assert tl.error is not None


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


def test_a_task_completed_by_its_callback_and_by_the_wait_completes_once():
    from taskgraph import scheduler

    g = TaskGraph("once")
    g.add_task("gA", lambda ctx: None, "gpu", writes=["a"])
    g.add_task("c", lambda ctx: None, "cpu", reads=["a"], writes=["s"])
    plan = scheduler.Plan(g)
    state = scheduler.StepState(plan, 0, plan.priorities({}))
    assert state.next_control().task == "gA"
    state.enqueued("gA", ["event"])
    assert state.completed("gA") == 1  # the callback: c is ready
    choice = state.next_control()  # the control thread still waits on gA ...
    assert (choice.action, choice.task) == ("await", "gA")
    assert state.completed("gA") == 0  # ... and completes nothing twice
    assert state.done == 1 and state.next_worker() == "c" and state.next_worker() is None
    state.completed("c")
    assert state.finished and state.next_control() is scheduler.STEP_DONE
