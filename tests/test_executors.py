"""The threaded, serial and replay executors make the same choices on one graph: they
drive one scheduling core (taskgraph.scheduler), so the control thread's dispatches and
waits and a worker's tasks come in the same order, whether time is real or simulated.

The graph is built so that the order is forced for the threaded executor too: one
worker, CPU tasks whose durations (sleeps) differ by several times, so the priorities
the previous step measured order them as the cost table does, and the GPU tasks are
released either at the step's start or by a CPU task far longer than a dispatch.
"""

import threading
import time

import numpy as np
import pytest

from taskgraph import (
    AfterStep,
    DataStore,
    Executor,
    FixedCosts,
    GraphError,
    Machine,
    Observer,
    ReplayExecutor,
    SerialExecutor,
    TaskGraph,
    ThreadedExecutor,
)

pytestmark = pytest.mark.timeout(120)

#: CPU task -> seconds it sleeps (and its cost in the replay's table).
CPU_S = {"c1": 0.12, "c2": 0.06, "c3": 0.01, "c4": 0.02}
#: GPU task -> device seconds in the replay's table (the real ones enqueue a marker).
GPU_S = {"gA": 1e-4, "gB": 1e-4, "gC": 1e-4, "gD": 1e-4}
STEPS = 2


def sleeper(seconds):
    return lambda ctx: time.sleep(seconds)


def enqueue_nothing(ctx):
    """A GPU task with no command of its own: the executor's marker completes it."""
    return None


def choice_graph():
    """c1, c2, c3 and gA, gB are ready at a step's start; gC waits for c1 and gD follows
    gC on the queue; c4 needs gA's result (a wait) and c3."""
    g = TaskGraph("choices")
    g.add_task("gA", enqueue_nothing, "gpu", writes=["a"], cost_hint=GPU_S["gA"])
    g.add_task("gB", enqueue_nothing, "gpu", writes=["b"], cost_hint=GPU_S["gB"])
    for name in ("c1", "c2", "c3"):
        g.add_task(name, sleeper(CPU_S[name]), "cpu", writes=[f"p_{name}"], cost_hint=CPU_S[name])
    g.add_task("gC", enqueue_nothing, "gpu", reads=["p_c1"], writes=["q"], cost_hint=GPU_S["gC"])
    g.add_task("gD", enqueue_nothing, "gpu", reads=["q"], writes=["r"], cost_hint=GPU_S["gD"])
    g.add_task(
        "c4", sleeper(CPU_S["c4"]), "cpu", reads=["a", "p_c3"], writes=["s"], cost_hint=CPU_S["c4"]
    )
    return g


def store():
    return DataStore({n: np.zeros(1) for n in ("a", "b", "p_c1", "p_c2", "p_c3", "q", "r", "s")})


class Choices(Observer):
    """Per step and lane, the spans in the order the lane reported them, as ``(kind,
    task, detail)``; device spans are left out (their lane is the queue's)."""

    wants_device_times = False

    def on_run_start(self, run):
        self.lanes = run.lanes
        self.by_lane = {}
        self.lock = threading.Lock()

    def on_span(self, lane, step, task, kind, start_ns, end_ns, detail=""):
        with self.lock:
            self.by_lane.setdefault((step, self.lanes[lane]), []).append((kind.value, task, detail))

    def of(self, step, lane, kinds=("dispatch", "wait", "idle", "cpu")):
        return [s for s in self.by_lane.get((step, lane), []) if s[0] in kinds]


def run_threaded(device, release):
    seen = Choices()
    ex = ThreadedExecutor(1, device, seen, release=release)
    assert ex.run(choice_graph(), store(), STEPS) == STEPS
    return seen


def run_serial(device):
    seen = Choices()
    ex = SerialExecutor(device, seen)
    assert ex.run(choice_graph(), store(), STEPS) == STEPS
    return seen


def run_replay():
    seen = Choices()
    ex = ReplayExecutor(Machine(cpu_workers=1), FixedCosts(cpu=CPU_S, device=GPU_S), seen)
    assert ex.run(choice_graph(), store(), STEPS) == STEPS
    return seen


#: What the policy chooses in every step: the control thread's actions with the idle
#: time before them (and what it waited for), and the worker's tasks.
CONTROL = [
    ("dispatch", "gA", ""),
    ("dispatch", "gB", ""),
    ("wait", "gA", "gA"),  # c4 needs it: only gA, not gB behind it
    ("idle", "gC", "c1"),
    ("dispatch", "gC", ""),
    ("dispatch", "gD", ""),
    ("idle", "gD", "gD"),
    ("wait", "gD", "gB,gC,gD"),  # nothing else left: every in-flight task at once
]
WORKER = ["c1", "c2", "c3", "c4"]


@pytest.mark.parametrize("release", ["callback", "wait"])
def test_threaded_serial_and_replay_make_the_same_choices(device, release):
    # Whether a callback or the wait completes gA, the control thread still waits on it.
    threaded, serial, replay = run_threaded(device, release), run_serial(device), run_replay()
    for step in range(STEPS):
        assert replay.of(step, "gpu-control") == CONTROL, step
        assert threaded.of(step, "gpu-control") == CONTROL, step
        for seen in (threaded, replay):
            assert [t for _, t, _ in seen.of(step, "cpu-worker-0", ("cpu",))] == WORKER, step
        # One thread: the control thread's choice while it has one, else the worker's.
        gpu = [t for _, t, _ in serial.of(step, "serial", ("dispatch",))]
        cpu = [t for _, t, _ in serial.of(step, "serial", ("cpu",))]
        assert gpu == [t for kind, t, _ in CONTROL if kind == "dispatch"], step
        assert cpu == WORKER, step
        order = [t for kind, t, _ in serial.of(step, "serial", ("dispatch", "cpu"))]
        assert order == ["gA", "gB", "c1", "gC", "gD", "c2", "c3", "c4"], step


class FailAt(Observer):
    """Raises from ``on_step_end`` at ``step``; records what the run told it."""

    def __init__(self, step):
        self.step, self.ends, self.error = step, [], None

    def on_step_end(self, step, start_ns, end_ns):
        self.ends.append(step)
        if step == self.step:
            raise KeyError("observer")

    def on_run_end(self, error):
        self.error = error


def cpu_graph():
    g = TaskGraph("cpu")
    g.add_task("a", lambda ctx: None, "cpu", writes=["x"])
    g.add_task("b", lambda ctx: None, "cpu", reads=["x"], writes=["y"])
    return g


EXECUTORS = {
    "threaded": lambda obs: ThreadedExecutor(1, observer=obs),
    "serial": lambda obs: SerialExecutor(observer=obs),
    "replay": lambda obs: ReplayExecutor(Machine(cpu_workers=1), FixedCosts(), obs),
}


@pytest.mark.timeout(30)
@pytest.mark.parametrize("kind", EXECUTORS)
def test_an_observer_raising_at_a_step_end_stops_every_executor_there(kind):
    fail, after = FailAt(4), []
    ex = EXECUTORS[kind]([fail, AfterStep(after.append)])
    assert isinstance(ex, Executor)
    data = DataStore({"x": np.zeros(1), "y": np.zeros(1)})
    with pytest.raises(KeyError, match="observer"):
        ex.run(cpu_graph(), data, steps=5, first_step=3)
    assert fail.ends == [3, 4]  # numbered from first_step; no step after the failing one
    assert after == [3]  # the observers after the failing one do not see that step end
    assert isinstance(fail.error, KeyError)  # on_run_end heard of it
    assert ex.steps_done == 2  # the step whose end raised counts as done
    assert not [t for t in threading.enumerate() if t.name.startswith("cpu-worker")]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("kind", EXECUTORS)
def test_stop_ends_every_executor_after_the_step_in_flight(kind):
    stop, ends = threading.Event(), []

    def hook(step):
        ends.append(step)
        if step == 1:
            stop.set()

    ex = EXECUTORS[kind](AfterStep(hook))
    data = DataStore({"x": np.zeros(1), "y": np.zeros(1)})
    assert ex.run(cpu_graph(), data, steps=5, stop=stop) == 2
    assert ends == [0, 1]


def test_the_replay_names_a_step_count_given_where_data_goes():
    ex = ReplayExecutor(Machine(cpu_workers=1), FixedCosts())
    with pytest.raises(GraphError, match=r"data must be a DataStore or None, got int 3"):
        ex.run(cpu_graph(), 3)
