"""Memory plans: exactly the transfers and maps the data flow needs, no more, no fewer."""

import numpy as np
import pytest

from profiles import Recorder
from taskgraph import CopyPolicy, DataStore, MappedPolicy, TaskGraph, ThreadedExecutor
from taskgraph.transfers import Segments, interval_parts, plan_copies, plan_maps, row_range

pytest_plugins = ["devices"]  # any_device_or_double: each device, and the discrete double
pytestmark = pytest.mark.timeout(60)


def noop(ctx):
    return None


def graph(*specs):
    g = TaskGraph("g")
    for name, affinity, reads, writes in specs:
        g.add_task(name, noop, affinity, reads=reads, writes=writes)
    return g


def copies(g, initial):
    plan = plan_copies(g, set(initial), lambda kind, base, lo, hi: noop)
    return [(s.kind, s.handle, s.before) for s in plan.inserted], plan


def maps(g, initial):
    plan = plan_maps(g, set(initial), lambda base, w: noop, lambda base: noop)
    return [(s.kind, s.handle, s.before) for s in plan.inserted], plan


def test_gpu_result_read_on_the_cpu_is_downloaded_once():
    g = graph(("k", "gpu", ["x"], ["x"]), ("c1", "cpu", ["x"], ["y"]), ("c2", "cpu", ["x"], []))
    inserted, _ = copies(g, {"x", "y"})
    assert inserted == [("d2h", "x", "c1")]


def test_cpu_result_read_on_the_gpu_is_uploaded_and_steady_state_counts():
    # the GPU reads y at the start of a step, which the CPU wrote in the step before
    g = graph(("k", "gpu", ["y"], ["x"]), ("c", "cpu", ["x"], ["y"]))
    inserted, plan = copies(g, {"x", "y"})
    assert inserted == [("h2d", "y", "k"), ("d2h", "x", "c")]
    assert plan.graph.names == ["h2d:y", "k", "d2h:x", "c"]


def test_parts_written_on_the_cpu_are_uploaded_as_one_interval():
    g = graph(
        ("m0", "cpu", [], ["f[0/2]"]), ("m1", "cpu", [], ["f[1/2]"]), ("k", "gpu", ["f"], ["z"])
    )
    inserted, _ = copies(g, {"f", "z"})
    assert inserted == [("h2d", "f", "k")]


def test_only_the_stale_part_moves():
    g = graph(("m0", "cpu", [], ["f[0/4]"]), ("k", "gpu", ["f"], ["z"]))
    inserted, _ = copies(g, {"f", "z"})
    assert inserted == [("h2d", "f[0/4]", "k")]


def test_one_side_graphs_need_no_transfer():
    g = graph(
        ("a", "cpu", ["x"], ["y"]),
        ("b", "cpu", ["y"], ["x"]),
        ("k", "gpu", ["u"], ["v"]),
        ("l", "gpu", ["v"], ["u"]),
    )
    assert copies(g, {"x", "y", "u", "v"})[0] == []


def test_a_write_needs_the_writers_side_valid_first():
    # the CPU writes half of x, which the GPU wrote whole: the other half must come down
    g = graph(("k", "gpu", [], ["x"]), ("c", "cpu", [], ["x[0/2]"]), ("l", "gpu", ["x"], []))
    inserted, _ = copies(g, {"x"})
    assert inserted == [("d2h", "x[0/2]", "c"), ("h2d", "x[0/2]", "l")]


def test_copy_plan_renames_sides_so_host_and_device_work_can_overlap():
    g = graph(("k", "gpu", ["x"], ["y"]), ("c", "cpu", ["x"], ["z"]))
    _, plan = copies(g, {"x", "y", "z"})
    # the CPU reads the host side of x while the GPU reads its device side: no edge
    assert not plan.graph.dag.has_edge("k", "c")
    assert plan.graph["c"].reads == ("x@host",)


def test_shared_maps_for_cpu_reads_and_unmaps_before_gpu_writes():
    g = graph(("k", "gpu", ["x"], ["x"]), ("c", "cpu", ["x"], ["y"]), ("l", "gpu", ["x"], []))
    inserted, plan = maps(g, {"x", "y"})
    # x: unmapped for k's write, mapped for c's read, and l may read it mapped; y is
    # only ever used by the CPU, so it stays mapped from one step to the next
    assert inserted == [("unmap", "x", "k"), ("map", "x", "c")]
    assert "map:x" in plan.graph["c"].after
    assert plan.end_state == {"x": "mapped-read", "y": "mapped-write"}


def test_shared_cpu_only_handles_stay_mapped():
    g = graph(("a", "cpu", ["x"], ["y"]), ("b", "cpu", ["y"], ["x"]))
    inserted, plan = maps(g, {"x", "y"})
    assert inserted == []  # mapped once, before the first step, by the policy
    assert set(plan.end_state.values()) == {"mapped-write"}


def test_segments_and_intervals():
    s = Segments("a")
    s.update(*(pytest.importorskip("fractions").Fraction(x) for x in ("1/4", "3/4")), lambda v: "b")
    assert [v for *_, v in s.pieces(0, 1)] == ["a", "b", "a"]
    from fractions import Fraction as F

    assert interval_parts("f", F(1, 4), F(3, 4)) == ["f[1/4]", "f[2/4]"]
    assert row_range(10, F(1, 3), F(2, 3)) == (3, 6)


# -- running under each policy ------------------------------------------------------------
SOURCE = """
__kernel void scale(__global float* a, const float s, const int n) {
    int i = get_global_id(0); if (i < n) a[i] *= s;
}
"""
N = 1000


def run_mixed(device, policy_cls, steps=6, observer=None):
    """GPU scales x; two CPU tasks add to halves of x and write y; GPU scales y."""
    import pyopencl as cl

    kernel = cl.Kernel(cl.Program(device.context, SOURCE).build(), "scale")
    store = DataStore({"x": np.linspace(1, 2, N, dtype=np.float32), "y": np.zeros(N, np.float32)})
    store.attach(policy_cls(device))
    g = TaskGraph("mixed")

    def scale(handle, factor):
        def fn(ctx):
            kernel.set_args(ctx.buffer(handle), np.float32(factor), np.int32(N))
            return cl.enqueue_nd_range_kernel(ctx.queue, kernel, (N,), None)

        return fn

    g.add_task("sx", scale("x", 1.5), "gpu", reads=["x"], writes=["x"])
    for h in range(2):
        lo, hi = h * N // 2, (h + 1) * N // 2

        def half(ctx, lo=lo, hi=hi):
            ctx["x"][lo:hi] += 0.25
            ctx["y"][lo:hi] = ctx["x"][lo:hi] * 0.5

        g.add_task(f"c{h}", half, "cpu", reads=[f"x[{h}/2]"], writes=[f"x[{h}/2]", f"y[{h}/2]"])
    g.add_task("sy", scale("y", 0.75), "gpu", reads=["y"], writes=["y"])
    ThreadedExecutor(2, device, observer).run(g, store, steps=steps)
    return store.read("x").copy(), store.read("y").copy()


def expected(steps=6):
    x = np.linspace(1, 2, N, dtype=np.float32)
    for _ in range(steps):
        x = x * np.float32(1.5) + np.float32(0.25)
        y = (x * np.float32(0.5)) * np.float32(0.75)
    return x, y


def test_both_policies_compute_the_same_bits(any_device_or_double):
    """On the discrete double every map and copy moves real bytes, so a missing one would
    leave a wrong result here."""
    ex, ey = expected()
    for policy in (MappedPolicy, CopyPolicy):
        x, y = run_mixed(any_device_or_double, policy)
        np.testing.assert_array_equal(x, ex, err_msg=policy.name)
        np.testing.assert_array_equal(y, ey, err_msg=policy.name)


def test_on_the_double_a_cpu_read_the_graph_does_not_declare_sees_stale_bytes(device):
    """What the double is for: a CPU task that reads x without declaring it gets no map,
    and on a discrete device it reads the bytes from before the kernel ran (on PoCL's
    own memory it would not notice)."""
    import pyopencl as cl

    double = device.as_discrete()
    kernel = cl.Kernel(cl.Program(double.context, SOURCE).build(), "scale")
    store = DataStore({"x": np.ones(N, np.float32), "seen": np.zeros(N, np.float32)})
    store.attach(MappedPolicy(double))

    def scale(ctx):
        kernel.set_args(ctx.buffer("x"), np.float32(3.0), np.int32(N))
        return cl.enqueue_nd_range_kernel(ctx.queue, kernel, (N,), None)

    def undeclared(ctx):
        ctx["seen"][:] = ctx["x"]  # x is not in its reads: nothing maps it

    g = TaskGraph("undeclared")
    g.add_task("scale", scale, "gpu", reads=["x"], writes=["x"])
    g.add_task("peek", undeclared, "cpu", after=["scale"], writes=["seen"])
    ThreadedExecutor(1, double).run(g, store, steps=1)
    assert (store.read("seen") == 1.0).all()  # stale
    assert (store.read("x") == 3.0).all()  # what a declared read would have seen


def test_copies_are_recorded_on_the_queue_and_the_control_thread(device):
    rec = Recorder()
    run_mixed(device, CopyPolicy, steps=3, observer=rec)
    tl = rec.timeline()
    lanes = tl.lanes
    on_queue = [e for e in tl.events if e.kind == "copy" and lanes[e.lane] == "opencl-queue"]
    names = {e.task for e in on_queue}
    dispatched = [e for e in tl.events if e.kind == "dispatch" and e.task in names]
    # each CPU task downloads its half of x, and of y, which it writes (a write may
    # leave part of its target as it was, so the writer's side must be current); x and y
    # (written on the host) go up whole before the kernels that read them
    assert names == {"d2h:x[0/2]", "d2h:x[1/2]", "d2h:y[0/2]", "d2h:y[1/2]", "h2d:x", "h2d:y"}
    assert {lanes[e.lane] for e in dispatched} == {"gpu-control"}
    assert len(on_queue) == 3 * len(names)
    assert tl.run.memory == "copy" and tl.run.inserted


def test_maps_are_recorded_in_shared_mode(device):
    rec = Recorder()
    run_mixed(device, MappedPolicy, steps=3, observer=rec)
    kinds = {e.kind for e in rec.timeline().events}
    assert "map" in kinds and "copy" not in kinds


@pytest.mark.parametrize("policy", [MappedPolicy, CopyPolicy])
def test_host_writes_outside_tasks_reach_the_device(any_device_or_double, policy):
    """DataStore.write (a checkpoint being loaded) is what the next kernel sees."""
    device = any_device_or_double
    store = DataStore({"x": np.zeros(N, np.float32), "y": np.zeros(N, np.float32)})
    store.attach(policy(device))
    store.write("x", np.full(N, 2.0, np.float32))
    import pyopencl as cl

    out = np.empty(N, np.float32)
    cl.enqueue_copy(device.queue, out, store.buffer("x"), is_blocking=True)
    assert (out == 2.0).all() and (store.read("x") == 2.0).all()


# -- double buffering ---------------------------------------------------------------------
def test_a_swap_carries_the_device_result_into_the_next_steps_plan():
    # k writes x_next from x on the device; the swap makes it next step's x, which the CPU
    # reads: a download every step (without the swap, x would never change)
    g = graph(("k", "gpu", ["x"], ["x_next"]), ("c", "cpu", ["x"], ["y"]))
    g.swap_after_step("x", "x_next")
    inserted, plan = copies(g, {"x", "x_next", "y"})
    assert inserted == [("d2h", "x", "c")]
    assert plan.graph.swaps == [("x", "x_next")]
    plain = graph(("k", "gpu", ["x"], ["x_next"]), ("c", "cpu", ["x"], ["y"]))
    assert copies(plain, {"x", "x_next", "y"})[0] == []
    # shared: the CPU's map of x goes with its buffer, which is x_next after the swap:
    # unmapped before the kernel writes it, and x mapped again for the CPU
    inserted, plan = maps(g, {"x", "x_next", "y"})
    assert inserted == [("unmap", "x_next", "k"), ("map", "x", "c")]


NEXT_SOURCE = """
__kernel void advance(__global const float* x, __global float* x_next, const int n) {
    int i = get_global_id(0); if (i < n) x_next[i] = x[i] * 1.5f + 0.25f;
}
"""


def run_double_buffered(device, policy, steps=5):
    """The GPU writes x_next from x, a CPU task reads x (the step's start) into y, and
    the two halves of x swap after each step."""
    import pyopencl as cl

    kernel = cl.Kernel(cl.Program(device.context, NEXT_SOURCE).build(), "advance")
    store = DataStore(
        {
            "x": np.linspace(1, 2, N, dtype=np.float32),
            "x_next": np.zeros(N, np.float32),
            "y": np.zeros(N, np.float32),
        }
    )
    store.attach(policy(device))
    g = TaskGraph("double-buffered")

    def advance(ctx):
        kernel.set_args(ctx.buffer("x"), ctx.buffer("x_next"), np.int32(N))
        return cl.enqueue_nd_range_kernel(ctx.queue, kernel, (N,), None)

    def halve(ctx):
        ctx["y"][:] = ctx["x"] * np.float32(0.5)

    g.add_task("advance", advance, "gpu", reads=["x"], writes=["x_next"])
    g.add_task("halve", halve, "cpu", reads=["x"], writes=["y"])
    g.swap_after_step("x", "x_next")
    ThreadedExecutor(1, device).run(g, store, steps=steps)
    return store.read("x").copy(), store.read("y").copy()


def test_double_buffered_steps_compute_the_same_bits_under_every_policy(any_device_or_double):
    from taskgraph import policy_for

    device = any_device_or_double
    x = np.linspace(1, 2, N, dtype=np.float32)
    for _ in range(5):
        y = x * np.float32(0.5)
        x = x * np.float32(1.5) + np.float32(0.25)
    policies = [MappedPolicy, CopyPolicy] + (
        [lambda d: policy_for("shared", d)] if device.zero_copy else []
    )
    for policy in policies:
        got_x, got_y = run_double_buffered(device, policy)
        np.testing.assert_array_equal(got_x, x, err_msg=str(policy))
        np.testing.assert_array_equal(got_y, y, err_msg=str(policy))


def test_timelines_keep_the_memory_facts_and_the_clock(any_device_or_double):
    rec = Recorder()
    device = any_device_or_double
    run_mixed(device, MappedPolicy, steps=2, observer=rec)
    tl = rec.timeline()
    assert tl.run.memory == "mapped" and tl.run.zero_copy == device.zero_copy
    assert tl.run.device_memory == device.facts()
    clock = tl.clock
    assert clock["start"]["host_ns"] < clock["end"]["host_ns"]
    assert clock["residual_ns"] == max(
        clock["start"]["uncertainty_ns"], clock["end"]["uncertainty_ns"]
    )
