"""The replay executor on hand-built graphs with known costs, the machine description and
the cost model's fit (no OpenCL needed)."""

import json

import pytest

from profiles import (
    Recorder,
    Timeline,
    check_nesting,
    chrome_trace,
    critical_path,
    fit_costs,
    step_summary,
    write_report,
)
from profiles.costmodel import FittedCosts, cpu_contention
from taskgraph import (
    FixedCosts,
    GraphError,
    KernelWaits,
    Link,
    Machine,
    MachineError,
    Overheads,
    Placeholder,
    ReplayExecutor,
    TaskGraph,
    plan_replay,
)
from taskgraph.replay import (
    graph_from_description,
    label_bytes,
    recorded_memory,
    replay_memory,
    slowdown_for,
)
from taskgraph.task import task_family

pytestmark = pytest.mark.timeout(300)

MS = 1e-3
US = 1e-6


def describe(tasks, handles=None, name="g"):
    """A ``run.structure``-style description from ``(name, affinity, reads, writes)``."""
    return {
        "name": name,
        "tasks": [
            {"name": n, "affinity": a, "reads": list(r), "writes": list(w), "after": []}
            for n, a, r, w in tasks
        ],
        "handles": handles or {},
    }


def replay(graph, costs, workers=1, steps=1, **machine):
    recorder = Recorder()
    executor = ReplayExecutor(Machine(cpu_workers=workers, **machine), costs, recorder)
    executor.run(graph, steps=steps, meta={"memory": "host"})
    return executor, recorder.timeline()


def spans(tl, kind=None, lane=None):
    out = [e for e in tl.events if (kind is None or e.kind == kind)]
    if lane is not None:
        out = [e for e in out if tl.lanes[e.lane] == lane]
    return out


def ms(ns):
    return ns * 1e-6


def test_chain_of_cpu_tasks_costs_their_sum_and_the_overheads():
    g = graph_from_description(
        describe([("a", "cpu", [], ["x"]), ("b", "cpu", ["x"], ["y"]), ("c", "cpu", ["y"], ["z"])])
    )
    costs = FixedCosts(cpu={"a": 1 * MS, "b": 2 * MS, "c": 3 * MS})
    ex, tl = replay(g, costs)
    assert ex.step_times_s == [pytest.approx(6 * MS, abs=1e-12)]
    ov = Overheads(worker_start_s=10 * US, worker_gap_s=8 * US, control_wake_s=5 * US)
    ex, tl = replay(g, FixedCosts(cpu=costs.cpu, overheads=ov), python_gil=False)
    # start latency, two gaps between the tasks, the control thread's wake-up at the end
    # (a latency: it passes while the worker runs its 8 us gap after the last task)
    assert ex.step_times_s[0] == pytest.approx(6 * MS + 10 * US + 16 * US + 5 * US, abs=1e-12)
    # with the interpreter lock, the woken control thread then waits for the worker to
    # finish its 8 us of Python after the last task
    ex, tl = replay(g, FixedCosts(cpu=costs.cpu, overheads=ov), python_gil=True)
    assert ex.step_times_s[0] == pytest.approx(6 * MS + 10 * US + 16 * US + 8 * US, abs=1e-12)
    cpu = spans(tl, "cpu")
    assert [e.task for e in cpu] == ["a", "b", "c"]
    assert [ms(e.start_ns) for e in cpu] == pytest.approx([0.010, 1.018, 3.026])


@pytest.mark.parametrize("workers, expected_ms", [(1, 4), (2, 2), (3, 2), (4, 1), (6, 1)])
def test_parallel_cpu_tasks_on_k_workers(workers, expected_ms):
    g = graph_from_description(describe([(f"t{i}", "cpu", [], [f"h{i}"]) for i in range(4)]))
    costs = FixedCosts(cpu={f"t{i}": 1 * MS for i in range(4)})
    ex, tl = replay(g, costs, workers=workers)
    assert ex.step_times_s[0] == pytest.approx(expected_ms * MS, abs=1e-12)
    assert tl.lanes == ["gpu-control", *[f"cpu-worker-{i}" for i in range(workers)], "opencl-queue"]
    assert len({e.lane for e in spans(tl, "cpu")}) == min(workers, 4)


def gpu_then_cpu():
    return graph_from_description(describe([("g", "gpu", [], ["x"]), ("c", "cpu", ["x"], ["y"])]))


def test_cpu_task_needing_a_gpu_result_waits_for_the_device():
    costs = FixedCosts(cpu={"c": 1 * MS}, dispatch={"g": 0.1 * MS}, device={"g": 2 * MS})
    ex, tl = replay(gpu_then_cpu(), costs)
    assert ex.step_times_s[0] == pytest.approx(3.1 * MS, abs=1e-12)
    ov = Overheads(wait_blocked_s=20 * US, worker_wake_s=30 * US)
    ex, tl = replay(gpu_then_cpu(), FixedCosts(**{**costs.__dict__, "overheads": ov}))
    assert ex.step_times_s[0] == pytest.approx(3.15 * MS, abs=1e-12)
    (wait,) = spans(tl, "wait")
    assert (wait.start_ns, wait.end_ns, wait.detail) == (100_000, 2_120_000, "g")
    (kernel,) = spans(tl, "gpu_kernel")
    assert (kernel.start_ns, kernel.end_ns, tl.lanes[kernel.lane]) == (
        100_000,
        2_100_000,
        "opencl-queue",
    )
    (cpu,) = spans(tl, "cpu")
    assert ms(cpu.start_ns) == pytest.approx(2.15)
    idle = [e for e in spans(tl, "idle", "cpu-worker-0") if e.task == "c"]
    assert idle and idle[0].detail == "g"  # the worker waited for g


def test_a_launch_figure_lets_the_kernel_start_during_its_dispatch():
    # dispatch 300 us, launch 40 us: the enqueue call submits the kernel before it returns
    costs = FixedCosts(
        cpu={"c": 1 * MS},
        dispatch={"g": 0.3 * MS},
        device={"g": 2 * MS},
        launch={"g": 40 * US},
    )
    ex, tl = replay(gpu_then_cpu(), costs)
    (kernel,) = spans(tl, "gpu_kernel")
    assert (kernel.start_ns, kernel.end_ns) == (40_000, 2_040_000)
    (dispatch,) = spans(tl, "dispatch")
    assert (dispatch.start_ns, dispatch.end_ns) == (0, 300_000)
    assert ex.step_times_s[0] == pytest.approx(3.04 * MS, abs=1e-12)
    # without a figure of its own the kernel waits for the dispatch's end (plus launch_s)
    ov = Overheads(launch_s=10 * US)
    costs = FixedCosts(cpu=costs.cpu, dispatch=costs.dispatch, device=costs.device, overheads=ov)
    ex, tl = replay(gpu_then_cpu(), costs)
    (kernel,) = spans(tl, "gpu_kernel")
    assert kernel.start_ns == 310_000
    assert ex.step_times_s[0] == pytest.approx(3.31 * MS, abs=1e-12)


def test_gpu_to_gpu_dependency_is_released_at_enqueue():
    g = graph_from_description(describe([("g1", "gpu", [], ["x"]), ("g2", "gpu", ["x"], ["y"])]))
    costs = FixedCosts(
        dispatch={"g1": 0.1 * MS, "g2": 0.1 * MS}, device={"g1": 2 * MS, "g2": 1 * MS}
    )
    ex, tl = replay(g, costs)
    # g2 is enqueued right after g1 (not after g1 completes) and runs after it on the queue
    assert ex.step_times_s[0] == pytest.approx(3.1 * MS, abs=1e-12)
    dispatch = spans(tl, "dispatch")
    assert [(e.task, e.start_ns) for e in dispatch] == [("g1", 0), ("g2", 100_000)]
    (wait,) = spans(tl, "wait")  # one wait covers both: the queue is in order
    assert wait.detail == "g1,g2"
    assert [ms(e.start_ns) for e in spans(tl, "gpu_kernel")] == pytest.approx([0.1, 2.1])


def copy_description():
    # g writes x on the device; c reads it on the host: copy mode inserts d2h:x.
    return describe(
        [("g", "gpu", [], ["x"]), ("c", "cpu", ["x"], ["y"])],
        handles={"x": [1_000_000, 1000], "y": [8, 1]},
    )


def test_copy_mode_transfer_costs_bytes_over_bandwidth_plus_latency():
    plan = plan_replay(copy_description(), "copy")
    assert [(s.name, s.kind, s.handle, s.before) for s in plan.inserted] == [
        ("d2h:x", "d2h", "x", "c")
    ]
    fn = plan.graph["d2h:x"].fn
    assert isinstance(fn, Placeholder) and fn.nbytes == 1_000_000
    costs = FixedCosts(
        cpu={"c": 1 * MS},
        dispatch={"g": 0.1 * MS, "d2h:x": 0.02 * MS},
        device={"g": 2 * MS},
        link=Link(bandwidth_gb_s=1.0, latency_us=10.0),
    )
    ex, tl = replay(plan.graph, costs)
    (copy,) = spans(tl, "copy")
    assert copy.task == "d2h:x" and copy.duration_ns == 1_010_000  # 1 MB at 1 GB/s + 10 us
    assert ms(copy.start_ns) == pytest.approx(2.1)  # after the kernel on the in-order queue
    # g 0.1 + 2 on the device, the copy 1.01, then c 1
    assert ex.step_times_s[0] == pytest.approx(4.11 * MS, abs=1e-12)
    # the machine's link wins over the cost model's
    ex, tl = replay(plan.graph, costs, link=Link(bandwidth_gb_s=2.0, latency_us=0.0))
    assert spans(tl, "copy")[0].duration_ns == 500_000


def test_half_a_handle_moves_half_its_bytes():
    assert label_bytes("x[1/2]", {"x": [1000, 10]}) == 500
    assert label_bytes("x[1:3/4]", {"x": [1000, 10]}) == 500  # rows 2..7 of 10 -> 5 rows
    assert label_bytes("x", {"x": [1000, 10]}) == 1000
    with pytest.raises(GraphError, match="'z'"):
        label_bytes("z", {"x": [1000, 10]})


def test_sync_tasks_go_first_among_ready_gpu_tasks():
    g = TaskGraph("sync-first")
    g.add_task("kernel", Placeholder(), "gpu", writes=["a"])
    g.add_task("map:b", Placeholder("map", "b", 64), "gpu", reads=["b"], sync=True)
    costs = FixedCosts(dispatch={"kernel": 1 * MS, "map:b": 0.01 * MS}, device={"kernel": 1 * MS})
    _, tl = replay(g, costs)
    assert [e.task for e in spans(tl, "dispatch")] == ["map:b", "kernel"]
    assert [
        e.kind for e in tl.events if e.task == "map:b" and tl.lanes[e.lane] == "opencl-queue"
    ] == ["map"]


def test_priorities_come_from_the_previous_steps_durations():
    # Added in the order C, D, A, B; A -> B is the long chain. Misleading hints make the
    # first step start C and D; the second step knows better.
    description = describe(
        [
            ("C", "cpu", [], ["c"]),
            ("D", "cpu", [], ["d"]),
            ("A", "cpu", [], ["a"]),
            ("B", "cpu", ["a"], ["b"]),
        ]
    )
    hints = {"C": 1.0, "D": 1.0, "A": 1e-6, "B": 1e-6}
    g = graph_from_description(description, hints)
    costs = FixedCosts(cpu={"A": 1 * MS, "B": 4 * MS, "C": 2 * MS, "D": 2 * MS})
    ex, tl = replay(g, costs, workers=2, steps=2)
    assert ex.step_times_s == pytest.approx([7 * MS, 5 * MS], abs=1e-12)
    first = sorted((e.start_ns, e.task) for e in spans(tl, "cpu") if e.step == 1)
    assert [t for _, t in first[:2]] == ["A", "C"]


def test_busy_threads_share_the_host_cores():
    g = graph_from_description(describe([("t0", "cpu", [], ["a"]), ("t1", "cpu", [], ["b"])]))
    costs = FixedCosts(cpu={"t0": 1 * MS, "t1": 1 * MS})
    ex, _ = replay(g, costs, workers=2, host_cores=1)
    assert ex.step_times_s[0] == pytest.approx(2 * MS, abs=1e-12)
    # a kernel on the host's cores (PoCL) and a CPU task: at half speed while both run
    g = graph_from_description(describe([("k", "gpu", [], ["a"]), ("c", "cpu", [], ["b"])]))
    costs = FixedCosts(cpu={"c": 1 * MS}, device={"k": 2 * MS})
    ex, tl = replay(g, costs, workers=1, host_cores=1, device_host_threads=1)
    assert ex.step_times_s[0] == pytest.approx(3 * MS, abs=1e-12)
    assert ms(spans(tl, "cpu")[0].end_ns) == pytest.approx(2.0)
    ex, _ = replay(g, costs, workers=1, host_cores=2, device_host_threads=1)
    assert ex.step_times_s[0] == pytest.approx(2 * MS, abs=1e-12)
    ex, _ = replay(g, costs, workers=1, host_cores=1, device_host_threads=0)  # a real GPU
    assert ex.step_times_s[0] == pytest.approx(2 * MS, abs=1e-12)


def test_a_slowdown_curve_applies_only_on_the_cores_it_was_fitted_on():
    g = graph_from_description(describe([("t0", "cpu", [], ["a"]), ("t1", "cpu", [], ["b"])]))
    curve = {"none/0": 1.0, "none/1": 2.0}  # side by side, each at half speed
    fitted = FixedCosts(cpu={"t0": 1 * MS, "t1": 1 * MS}, cpu_slowdown=curve)
    fitted.slowdown_fitted_on = (2, 0)
    # on the cores it was measured on: the curve
    ex, _ = replay(g, fitted, workers=2, host_cores=2)
    assert ex.cpu_slowdown == curve and ex.step_times_s[0] == pytest.approx(2 * MS, abs=1e-12)
    assert slowdown_for(fitted, Machine(host_cores=2)) == curve
    # eight cores, or a device taking host threads: the cores are shared by the rule
    for machine in ({"host_cores": 8}, {"host_cores": 2, "device_host_threads": 2}):
        ex, _ = replay(g, fitted, workers=2, **machine)
        assert ex.cpu_slowdown == {} and ex.step_times_s[0] == pytest.approx(MS, abs=1e-12)
    # a model that does not say where its curve comes from keeps it everywhere
    anywhere = FixedCosts(cpu={"t0": 1 * MS, "t1": 1 * MS}, cpu_slowdown=curve)
    ex, _ = replay(g, anywhere, workers=2, host_cores=8)
    assert ex.cpu_slowdown == curve and ex.step_times_s[0] == pytest.approx(2 * MS, abs=1e-12)
    assert slowdown_for(FixedCosts(), Machine(host_cores=2)) == {}


def test_a_kernel_ending_while_the_control_thread_dispatches_waits_for_the_lock():
    # c0 (0.1 ms) releases k, whose dispatch keeps the control thread in Python from 0.1
    # to 2.1 ms; c's nogil kernel ends at 1 ms, but c returns to Python only at 2.1 ms,
    # when the control thread blocks on the device.
    g = graph_from_description(
        describe([("c0", "cpu", [], ["a"]), ("k", "gpu", ["a"], ["b"]), ("c", "cpu", [], ["d"])])
    )
    costs = FixedCosts(cpu={"c0": 0.1 * MS, "c": 1 * MS}, dispatch={"k": 2 * MS}, device={"k": 0})
    _, tl = replay(g, costs, workers=2, python_gil=True)
    cpu = {e.task: (e.start_ns, e.end_ns) for e in spans(tl, "cpu")}
    assert cpu == {"c0": (0, 100_000), "c": (0, 2_100_000)}
    _, tl = replay(g, costs, workers=2, python_gil=False)
    assert {e.task: e.end_ns for e in spans(tl, "cpu")}["c"] == 1_000_000


def test_speed_factors_per_device_and_per_task():
    costs = FixedCosts(cpu={"c": 1 * MS}, device={"g": 2 * MS})
    ex, _ = replay(gpu_then_cpu(), costs, gpu_speed=2.0)
    assert ex.step_times_s[0] == pytest.approx(2 * MS, abs=1e-12)
    ex, _ = replay(gpu_then_cpu(), costs, gpu_speed=2.0, task_speed={"c": 0.5})
    assert ex.step_times_s[0] == pytest.approx(3 * MS, abs=1e-12)
    assert task_family("collide_ls[2]") == "collide_ls"
    assert task_family("d2h:force[0/2]") == "d2h:force"


def test_the_predicted_timeline_is_an_ordinary_timeline(tmp_path):
    plan = plan_replay(copy_description(), "copy")
    costs = FixedCosts(
        cpu={"c": 1 * MS}, dispatch={"g": 0.1 * MS}, device={"g": 2 * MS}, link=Link(1.0, 10.0)
    )
    recorder = Recorder()
    ReplayExecutor(Machine(name="m", cpu_workers=2), costs, recorder).run(
        plan.graph, steps=5, meta={"memory": "copy", "graph": copy_description()}
    )
    tl = recorder.timeline()
    assert tl.run.predicted is True and tl.run.machine["name"] == "m"
    assert tl.run.memory == "copy" and tl.run.cpu_workers == 2
    assert tl.executor == "replay" and len(tl.steps) == 5
    assert check_nesting(chrome_trace(tl)) == []
    assert step_summary(tl, 1)["step_ms"]["median"] == pytest.approx(4.11)
    assert [p["task"] for p in critical_path(tl, 2)] == ["g", "d2h:x", "c"]
    loaded = Timeline.load(tl.save(tmp_path / "timeline.json"))
    assert loaded.events == tl.events
    text = write_report([("predicted", tl)], tmp_path / "report.html").read_text()
    assert "PREDICTED" in text


def test_mapped_mode_graph_cannot_run_without_zero_copy():
    plan = plan_replay(copy_description(), "mapped")
    assert [s.kind for s in plan.inserted] == ["unmap", "map"]
    with pytest.raises(MachineError, match="zero-copy"):
        replay(plan.graph, FixedCosts(), zero_copy=False)


def test_older_timelines_shared_is_read_as_mapped_and_shared_mode_resolves():
    old, mapped = (
        plan_replay(copy_description(), "shared"),
        plan_replay(copy_description(), "mapped"),
    )
    assert old.inserted == mapped.inserted and old.graph.names == mapped.graph.names
    assert recorded_memory("shared") == "mapped" and recorded_memory("svm") == "svm"
    # shared, the best zero-copy memory: the recording's zero-copy mechanism, else mapped
    assert replay_memory("shared", "svm") == "svm"
    assert replay_memory("shared", "shared") == "mapped"  # an older mapped recording
    assert replay_memory("shared", "copy") == "mapped"
    assert replay_memory("copy", "svm") == "copy"
    with pytest.raises(GraphError, match="memory mode must be one of mapped, svm"):
        plan_replay(copy_description(), "zero")


def test_svm_plan_inserts_nothing():
    plan = plan_replay(copy_description(), "svm")
    assert plan.inserted == [] and plan.graph.names == [
        t["name"] for t in copy_description()["tasks"]
    ]


# -- the machine description ------------------------------------------------------------
def test_machine_round_trips_through_dict_json_and_toml(tmp_path):
    m = Machine(
        name="box",
        cpu_workers=3,
        host_cores=4,
        cpu_speed=0.5,
        task_speed={"collide_ss": 2.0},
        zero_copy=False,
        link=Link(6.0, 10.0),
    )
    assert Machine.from_dict(m.to_dict()) == m
    path = tmp_path / "box.json"
    path.write_text(json.dumps(m.to_dict()))
    assert Machine.load(path) == m
    toml = tmp_path / "box.toml"
    toml.write_text(
        'name = "box"\ncpu_workers = 3\nhost_cores = 4\ncpu_speed = 0.5\nzero_copy = false\n'
        "[task_speed]\ncollide_ss = 2.0\n[link]\nbandwidth_gb_s = 6.0\nlatency_us = 10.0\n"
    )
    assert Machine.load(toml) == m
    assert m.speed("collide_ss", "gpu") == 2.0 and m.speed("other", "cpu") == 0.5


@pytest.mark.parametrize(
    "data, message",
    [
        ({"cpu_wokers": 3}, "unknown field 'cpu_wokers'"),
        ({"cpu_workers": 0}, "cpu_workers must be a positive integer, got 0"),
        ({"cpu_workers": True}, "cpu_workers must be a positive integer, got True"),
        ({"device_host_threads": -1}, "device_host_threads must be a non-negative integer"),
        ({"cpu_speed": -1}, "cpu_speed must be a positive number, got -1"),
        ({"gpu_speed": 10**400}, "gpu_speed must be finite, got ~10"),
        ({"zero_copy": "yes"}, "zero_copy must be true or false, got 'yes'"),
        ({"name": 3}, "name must be a string, got 3"),
        ({"link": {"bandwidth_gb_s": 0}}, "link.bandwidth_gb_s must be a positive number"),
        ({"link": {"latency_us": 1}}, "missing field link.bandwidth_gb_s"),
        ({"link": 6.0}, r"\[link\] must be a table, got 6.0"),
        ({"link": {"bandwidth_gb_s": 1, "lat": 2}}, "unknown field 'link.lat'"),
        ({"task_speed": {"a": "fast"}}, r"task_speed\['a'\] must be a number, got 'fast'"),
        ({"task_speed": {"a": 0}}, r"task_speed\['a'\] must be a positive number, got 0"),
        ({"map_us": -1.0}, "map_us must be a non-negative number"),
    ],
)
def test_bad_machine_fields_are_named(data, message):
    with pytest.raises(MachineError, match=f"^machine: {message}"):
        Machine.from_dict(data)


def test_absent_and_null_machine_fields_keep_the_defaults():
    assert Machine.from_dict({}) == Machine()
    assert Machine.from_dict({"cpu_workers": None, "link": None, "map_us": None}) == Machine()
    assert Machine.from_dict({"link": {"bandwidth_gb_s": 2}}).link == Link(2.0, 0.0)


def test_bad_machine_files_are_named(tmp_path):
    with pytest.raises(MachineError, match="does not exist"):
        Machine.load(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(MachineError, match="not valid JSON"):
        Machine.load(bad)
    toml = tmp_path / "bad.toml"
    toml.write_text("cpu_speed = 0\n")
    with pytest.raises(
        MachineError, match=r"machine file '.*bad.toml': cpu_speed must be a positive"
    ):
        Machine.load(toml)
    with pytest.raises(MachineError, match="expected a .json or .toml file"):
        Machine.load(tmp_path)
    with pytest.raises(MachineError, match="cpu_workers"):
        ReplayExecutor(Machine(), FixedCosts())


# -- the cost model -----------------------------------------------------------------------
def two_copies_description():
    return describe(
        [
            ("g", "gpu", [], ["x", "w"]),
            ("c", "cpu", ["x"], ["y"]),
            ("d", "cpu", ["w"], ["v"]),
            ("k", "gpu", ["y", "v"], ["z"]),
        ],
        handles={"x": [400_000, 100], "w": [100_000, 100], "y": [200_000, 100], "v": [8, 1]},
    )


def test_fitted_costs_recover_the_costs_that_made_a_timeline(tmp_path):
    plan = plan_replay(two_copies_description(), "copy")
    true = FixedCosts(
        cpu={"c": 0.3 * MS, "d": 0.5 * MS},
        dispatch={"g": 40 * US, "k": 30 * US},
        default_dispatch_s=10 * US,
        device={"g": [("a", "gpu_kernel", 0.4 * MS), ("b", "gpu_kernel", 0.6 * MS)], "k": 0.2 * MS},
        link=Link(bandwidth_gb_s=2.0, latency_us=15.0),
        overheads=Overheads(worker_wake_s=20 * US, wait_blocked_s=5 * US, command_gap_s=2 * US),
    )
    recorder = Recorder()
    machine = Machine(cpu_workers=2)
    first = ReplayExecutor(machine, true, recorder)
    meta = {"memory": "copy", "graph": two_copies_description()}
    meta["inserted"] = [[s.name, s.kind, s.handle, s.before] for s in plan.inserted]
    first.run(plan.graph, steps=12, meta=meta)
    tl = recorder.timeline()
    fitted = fit_costs(tl)
    assert fitted.tasks["c"].median_us == pytest.approx(300, abs=1e-3)
    assert fitted.tasks["d"].spread_us == pytest.approx((500, 500), abs=1e-3)
    assert fitted.tasks["g"].median_us == pytest.approx(1000, abs=1e-3)
    assert [c[0] for c in fitted.tasks["g"].commands] == ["a", "b"]
    assert fitted.tasks["g"].dispatch_us[6] == pytest.approx(40, abs=1e-3)
    assert fitted.link.bandwidth_gb_s == pytest.approx(2.0, rel=1e-6)
    assert fitted.link.latency_us == pytest.approx(15.0, abs=1e-3)
    assert fitted.overheads.worker_wake_s == pytest.approx(20 * US, abs=1e-9)
    assert fitted.overheads.wait_blocked_s == pytest.approx(5 * US, abs=1e-9)
    assert fitted.overheads.command_gap_s == pytest.approx(2 * US, abs=1e-9)
    # the fitted model replays the run it was fitted to
    second = ReplayExecutor(machine, fitted, Recorder())
    second.run(plan.graph, steps=12, meta=meta)
    assert second.step_times_s[1:] == pytest.approx(first.step_times_s[1:], rel=1e-6)
    # and survives JSON
    loaded = FittedCosts.load(fitted.save(tmp_path / "costs.json"))
    assert loaded.to_dict() == fitted.to_dict()
    # a timeline without copies has no link, and says so
    mapped = plan_replay(two_copies_description(), "mapped")
    rec = Recorder()
    ReplayExecutor(machine, true, rec).run(mapped.graph, steps=4, meta={"memory": "mapped"})
    no_link = fit_costs(rec.timeline())
    assert no_link.link is None and "no copies" in no_link.link_note


def test_sampled_costs_vary_by_step_reproducibly():
    plan = plan_replay(two_copies_description(), "copy")
    recorder = Recorder()
    costs = FixedCosts(
        cpu={"c": 0.3 * MS, "d": 0.5 * MS}, device={"g": 1 * MS, "k": 0.2 * MS}, link=Link(2.0, 0)
    )
    ReplayExecutor(Machine(cpu_workers=2), costs, recorder).run(plan.graph, steps=4)
    fitted = fit_costs(recorder.timeline())
    fitted.tasks["c"].work_us[:] = [100.0 * (i + 1) for i in range(len(fitted.tasks["c"].work_us))]
    sample = fitted.with_variability("sample", seed=3)
    draws = [sample.work_s("c", "cpu", step) for step in range(20)]
    assert len(set(draws)) > 10 and draws == [sample.work_s("c", "cpu", s) for s in range(20)]
    assert fitted.work_s("c", "cpu", 5) == fitted.tasks["c"].median_us * 1e-6


def kernel_beside_cpu():
    """A 1 ms kernel ``k`` and an independent 0.3 ms CPU task ``c``: the worker, woken at
    the step's start, is ready 100 us later, while ``k`` holds both host cores."""
    description = describe([("k", "gpu", [], ["x"]), ("c", "cpu", [], ["y"])])
    costs = FixedCosts(
        cpu={"c": 0.3 * MS},
        dispatch={"k": 10 * US},
        device={"k": 1 * MS},
        overheads=Overheads(worker_start_s=100 * US),
    )
    return description, costs


def test_a_woken_thread_waits_for_the_kernels_end_as_often_as_the_model_says():
    description, costs = kernel_beside_cpu()
    graph = graph_from_description(description)
    cores = {"host_cores": 2, "device_host_threads": 2}
    # never waits: from 100 us c shares 2 cores with the kernel's 2 threads (rate 2/3): c's
    # 300 us end at 550 us, when the kernel has 610 of its 1000 us left: it ends at 1160
    ex, tl = replay(graph, costs, **cores)
    assert ex.step_times_s == [pytest.approx(1.16 * MS, abs=1e-12)]
    # always waits: ready at 100 us, run after the kernel's end (1010 us) and 100 us more
    waits = FixedCosts(**{**costs.__dict__, "kernel_waits": KernelWaits(worker_start=1.0)})
    ex, tl = replay(graph, waits, **cores)
    (cpu,) = spans(tl, "cpu")
    assert (cpu.start_ns, cpu.end_ns) == (1_110_000, 1_410_000)
    assert ex.step_times_s == [pytest.approx(1.41 * MS, abs=1e-12)]
    # half of them: a running sum from 0.5, so the first step waits and the second does not
    half = FixedCosts(**{**costs.__dict__, "kernel_waits": KernelWaits(worker_start=0.5)})
    ex, _ = replay(graph, half, steps=2, **cores)
    assert ex.step_times_s == pytest.approx([1.41 * MS, 1.16 * MS], abs=1e-12)
    # a device with its own processors holds no host core: nothing to wait for
    ex, _ = replay(graph, waits, host_cores=2, device_host_threads=0)
    assert ex.step_times_s == [pytest.approx(1.01 * MS, abs=1e-12)]


@pytest.mark.parametrize("fraction", [0.0, 1.0])
def test_the_fit_finds_how_often_a_wake_up_waited_for_the_kernel(fraction):
    description, costs = kernel_beside_cpu()
    graph = graph_from_description(description)
    true = FixedCosts(**{**costs.__dict__, "kernel_waits": KernelWaits(worker_start=fraction)})
    recorder = Recorder()
    machine = Machine(cpu_workers=1, host_cores=2, device_host_threads=2)
    first = ReplayExecutor(machine, true, recorder)
    first.run(graph, steps=6, meta={"memory": "host", "graph": description})
    # recorded under processor sharing: fitted under it (no slowdown curve)
    fitted = fit_costs(recorder.timeline(), host_cores=2, device_host_threads=2, slowdown=False)
    assert fitted.kernel_waits.worker_start == fraction
    assert fitted.kernel_wake_ups["worker_start"] == {
        "waited": 5 * int(fraction),
        "shared": 5 * int(1 - fraction),
    }
    # the latency is the wait's 100 us, after the kernel's end where it waited for it
    assert fitted.overheads.worker_start_s == pytest.approx(100 * US, abs=1e-9)
    assert fitted.tasks["c"].median_us == pytest.approx(300, abs=1e-3)
    second = ReplayExecutor(machine, fitted, Recorder())
    second.run(graph, steps=6, meta={"memory": "host"})
    assert second.step_times_s[1:] == pytest.approx(first.step_times_s[1:], abs=1e-9)
    # with the slowdown curve (the task alone beside a kernel or nothing: full speed) the
    # task's work is its recorded span, and the replay gives the recording back as well
    curved = fit_costs(recorder.timeline(), host_cores=2, device_host_threads=2)
    assert curved.cpu_slowdown == {"throughout/0" if fraction == 0 else "none/0": 1.0}
    assert curved.tasks["c"].median_us == pytest.approx(450 if fraction == 0 else 300, abs=1e-3)
    third = ReplayExecutor(machine, curved, Recorder())
    third.run(graph, steps=6, meta={"memory": "host"})
    assert third.step_times_s[1:] == pytest.approx(first.step_times_s[1:], abs=1e-9)


def test_cpu_contention_bins_each_cpu_span_by_the_kernels_and_threads_beside_it():
    description, costs = kernel_beside_cpu()
    graph = graph_from_description(description)
    cores = {"host_cores": 2, "device_host_threads": 2}
    # beside the kernel from 100 us to 550 us (test above), alone on the host
    _, tl = replay(graph, costs, steps=3, **cores)
    assert cpu_contention(tl) == {"c": {"throughout/0": {"n": 2, "median_us": 450.0}}}
    # after the kernel's end: 300 us beside nothing
    waits = FixedCosts(**{**costs.__dict__, "kernel_waits": KernelWaits(worker_start=1.0)})
    _, tl = replay(graph, waits, steps=3, **cores)
    assert cpu_contention(tl) == {"c": {"none/0": {"n": 2, "median_us": 300.0}}}
    # two workers, two 300 us tasks side by side after a 10 us kernel: one other busy each
    two = describe([("k", "gpu", [], ["x"]), ("c", "cpu", [], ["y"]), ("d", "cpu", [], ["z"])])
    side = FixedCosts(
        cpu={"c": 0.3 * MS, "d": 0.3 * MS},
        dispatch={"k": 10 * US},
        device={"k": 10 * US},
        overheads=Overheads(worker_start_s=100 * US),
    )
    _, tl = replay(graph_from_description(two), side, workers=2, steps=3)
    beside = {"none/1": {"n": 2, "median_us": 300.0}}
    assert cpu_contention(tl) == {"c": beside, "d": beside}
