"""A graph whose tasks can run on either side, and whose best placement is known.

Two tasks of affinity ``any``, each with an OpenCL and a numba implementation that give
the same result, one of them doing its work ``REPEAT`` (10) times over by construction:

- ``relax`` (u -> w, ``PASSES`` Jacobi passes of a 3-point average): the numba
  implementation recomputes the whole sweep ``REPEAT`` times, so it is 10x cheaper on the
  GPU side;
- ``moments`` (w -> moments: sum and sum of squares): the OpenCL implementation loops over
  the field ``REPEAT`` times in every work item's share, so it is 10x cheaper on the CPU.

A pinned CPU task (``scale``) then normalises ``u`` from ``w`` and the moments. The best
placement is therefore ``relax=gpu moments=cpu``; :func:`place` calibrates both sides,
predicts every candidate placement by replay and finds it.

Run: ``python examples/placement_graph.py``
"""

from __future__ import annotations

import numba
import numpy as np

from taskgraph import (
    DataStore,
    Machine,
    TaskGraph,
    ThreadedExecutor,
    open_device,
    policy_for,
)
from taskgraph.placement import Placement, calibrate, choose, heft, predict_step

REPEAT = 10  #: how many times over the costly side does its work
PASSES = 4  #: Jacobi passes of relax

SOURCE = """
__kernel void relax(__global const float* u, __global float* w, const int n,
                    const int passes) {
    int i = get_global_id(0);
    if (i >= n) return;
    /* passes of the 3-point average of the 5-point neighbourhood, unrolled per item */
    float v = u[i];
    for (int p = 0; p < passes; ++p) {
        float l = u[i > 0 ? i - 1 : i], r = u[i < n - 1 ? i + 1 : i];
        v = 0.25f * l + 0.5f * v + 0.25f * r;
    }
    w[i] = v;
}
__kernel void moments(__global const float* w, __global double* out, const int n,
                      const int repeat) {
    /* one work item; the sum is recomputed repeat times over (the costly side) */
    if (get_global_id(0) != 0) return;
    double s = 0.0, s2 = 0.0;
    for (int r = 0; r < repeat; ++r) {
        s = 0.0; s2 = 0.0;
        for (int i = 0; i < n; ++i) { double x = w[i]; s += x; s2 += x * x; }
    }
    out[0] = s; out[1] = s2;
}
"""


@numba.njit(nogil=True, cache=True)
def relax_cpu(u, w, passes, repeat):
    """relax's kernel in numba, the sweep recomputed ``repeat`` times (the costly side).
    u, w (n,) float32; the same float32 operations as the kernel."""
    n = u.shape[0]
    for _ in range(repeat):
        for i in range(n):
            v = u[i]
            left = u[i - 1] if i > 0 else u[i]
            right = u[i + 1] if i < n - 1 else u[i]
            for _p in range(passes):
                v = np.float32(0.25) * left + np.float32(0.5) * v + np.float32(0.25) * right
            w[i] = v


@numba.njit(nogil=True, cache=True)
def moments_cpu(w, out):
    """Sum and sum of squares of w (n,) float32 in float64, in index order."""
    s = 0.0
    s2 = 0.0
    for i in range(w.shape[0]):
        x = np.float64(w[i])
        s += x
        s2 += x * x
    out[0] = s
    out[1] = s2


@numba.njit(nogil=True, cache=True)
def scale_cpu(w, moments, u):
    """u = (w - mean) / rms about the mean, float32."""
    n = w.shape[0]
    mean = moments[0] / n
    var = max(moments[1] / n - mean * mean, 1e-30)
    inv = 1.0 / np.sqrt(var)
    for i in range(n):
        u[i] = np.float32((np.float64(w[i]) - mean) * inv)


def build_graph(device, n: int) -> TaskGraph:
    """The step graph; the OpenCL kernels are built once for ``device``."""
    import pyopencl as cl

    program = device.program("placement_graph", lambda ctx: cl.Program(ctx, SOURCE).build())
    relax_k, moments_k = cl.Kernel(program, "relax"), cl.Kernel(program, "moments")
    g = TaskGraph("placement_graph")

    def relax_gpu(ctx):
        relax_k.set_args(ctx.buffer("u"), ctx.buffer("w"), np.int32(n), np.int32(PASSES))
        return [("relax", cl.enqueue_nd_range_kernel(ctx.queue, relax_k, (n,), None))]

    def moments_gpu(ctx):
        moments_k.set_args(ctx.buffer("w"), ctx.buffer("moments"), np.int32(n), np.int32(REPEAT))
        return [("moments", cl.enqueue_nd_range_kernel(ctx.queue, moments_k, (1,), None))]

    g.add_task(
        "relax",
        None,
        "any",
        reads=["u"],
        writes=["w"],
        impls={"gpu": relax_gpu, "cpu": lambda ctx: relax_cpu(ctx["u"], ctx["w"], PASSES, REPEAT)},
    )
    g.add_task(
        "moments",
        None,
        "any",
        reads=["w"],
        writes=["moments"],
        impls={"gpu": moments_gpu, "cpu": lambda ctx: moments_cpu(ctx["w"], ctx["moments"])},
    )
    g.add_task(
        "scale",
        lambda ctx: scale_cpu(ctx["w"], ctx["moments"], ctx["u"]),
        "cpu",
        reads=["w", "moments"],
        writes=["u"],
    )
    return g


def initial_data(n: int, seed: int = 3) -> DataStore:
    rng = np.random.default_rng(seed)
    return DataStore(
        {
            "u": rng.uniform(-1, 1, n).astype(np.float32),
            "w": np.zeros(n, np.float32),
            "moments": np.zeros(2, np.float64),
        }
    )


#: The placement the costs were built to favour.
KNOWN_BEST = Placement.of({"relax": "gpu", "moments": "cpu"})


def place(device, n: int = 1 << 16, mode: str = "mapped", cpu_workers: int = 2):
    """Calibrate both sides on scratch data, then choose: the :class:`taskgraph.placement.
    Choice` (HEFT as the search's baseline) and the measured :class:`SideCosts`."""
    graph = build_graph(device, n)

    def run(pinned: TaskGraph, steps: int, observer) -> None:
        data = initial_data(n)
        data.attach(policy_for(mode, device))
        ThreadedExecutor(cpu_workers, device, observer).run(pinned, data, steps)

    measured = calibrate(graph, run)
    sizes = {k: [int(a.nbytes), int(a.shape[0])] for k, a in initial_data(n).items()}
    costs = measured.fixed()  # one table per side answers for either placement
    machine = Machine("this machine", cpu_workers=cpu_workers)
    memory = "mapped" if mode in ("mapped", "shared") else mode

    def cost(task: str, side: str) -> float:
        value = measured.cost(task, side)
        return graph[task].cost_hint if value is None else value

    from taskgraph.placement import crossing_transfers

    baseline, _ = heft(graph, cost, crossing_transfers(graph, sizes, None), cpu_workers)
    choice = choose(
        graph,
        lambda p: predict_step(graph, p, costs, machine, memory, sizes, cpu_workers),
        start=Placement.uniform(graph, "gpu"),
        baseline=baseline,
    )
    return choice, measured


def main(n: int = 1 << 16) -> None:
    device = open_device()
    choice, _ = place(device, n)
    for c in choice.candidates:
        print(f"{c.predicted_s * 1e3:9.3f} ms  {c.placement.label():30s} {c.origin}")
    print(f"chosen: {choice.chosen.placement.label()}: {choice.reason}")


if __name__ == "__main__":
    main()
