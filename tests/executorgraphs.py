"""Graphs, stores and kernels the executor tests share (tests/test_scheduler.py,
test_events.py, test_threaded.py)."""

import threading

import numpy as np

from taskgraph import DataStore, MappedPolicy, TaskGraph

SOURCE = """
__kernel void add_one(__global float* a, const int n) {
    int i = get_global_id(0); if (i < n) a[i] += 1.0f;
}
__kernel void times_two(__global float* a, const int n) {
    int i = get_global_id(0); if (i < n) a[i] *= 2.0f;
}
"""
N = 4096


def build_kernels(device):
    """``add_one`` and ``times_two`` on ``device``, by name."""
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
    s.attach(MappedPolicy(device))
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


def counting_graph():
    """A CPU task writes x_next = x + 1; x and x_next swap after every step."""
    g = TaskGraph("count")

    def advance(ctx):
        ctx["x_next"][:] = ctx["x"] + 1

    g.add_task("advance", advance, "cpu", reads=["x"], writes=["x_next"])
    g.swap_after_step("x", "x_next")
    return g
