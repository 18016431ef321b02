"""A custom task graph: OpenCL kernels on the GPU control thread, numba on CPU workers.

Each step smooths a 1D field on the device, measures its norm on the CPU in two halves
at once (one task per half, writing disjoint parts of one handle), and rescales the
field on the device by the norm, while a third CPU task histograms the previous field.
The run's timeline is written as JSON.

Run: ``python examples/custom_graph.py --steps 20 --out out/custom_graph``

Benchmark it against a numpy version of the same step, and gate a change with a baseline
(``docs/benchmarks.md``)::

    hetsim bench --graph examples/custom_graph.py:build \
        --reference examples/custom_graph.py:reference --json out/graph.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numba
import numpy as np

from profiles import Recorder
from taskgraph import (
    DataStore,
    TaskGraph,
    ThreadedExecutor,
    open_device,
    part,
    policy_for,
    resolve_mode,
)

SMOOTH_SOURCE = """
__kernel void smooth(__global const float* u, __global float* w, const int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    float left = u[i > 0 ? i - 1 : i];
    float right = u[i < n - 1 ? i + 1 : i];
    w[i] = 0.25f * left + 0.5f * u[i] + 0.25f * right;
}
__kernel void rescale(__global const float* w, __global const double* factor,
                      __global float* u, const int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    u[i] = (float)(w[i] * factor[0]);
}
"""


@numba.njit(nogil=True, cache=True)
def sum_of_squares(w, lo, hi):
    """Sum of ``w[lo:hi]**2`` in float64. w: (n,) float32."""
    total = 0.0
    for i in range(lo, hi):
        total += float(w[i]) * float(w[i])
    return total


@numba.njit(nogil=True, cache=True)
def histogram(u, counts):
    """Counts of ``u`` (n,) in ``counts.size`` equal bins over [-1, 1]."""
    counts[:] = 0
    bins = counts.size
    for x in u:
        b = int((x + 1.0) * 0.5 * bins)
        counts[min(max(b, 0), bins - 1)] += 1


def build_graph(device, n: int, halves: int = 2) -> TaskGraph:
    """The step graph; kernels are built once for ``device``."""
    import pyopencl as cl

    program = device.program("custom_graph", lambda ctx: cl.Program(ctx, SMOOTH_SOURCE).build())
    smooth_k, rescale_k = cl.Kernel(program, "smooth"), cl.Kernel(program, "rescale")
    g = TaskGraph("custom_graph")

    g.add_task(
        "histogram",
        lambda ctx: histogram(ctx["u"], ctx["counts"]),
        "cpu",
        reads=["u"],
        writes=["counts"],
    )

    def smooth(ctx):
        smooth_k.set_args(ctx.buffer("u"), ctx.buffer("w"), np.int32(n))
        return cl.enqueue_nd_range_kernel(ctx.queue, smooth_k, (n,), None)

    g.add_task("smooth", smooth, "gpu", reads=["u"], writes=["w"])

    for h in range(halves):
        lo, hi = (n * h) // halves, (n * (h + 1)) // halves

        def norm_part(ctx, h=h, lo=lo, hi=hi):
            ctx["partial"][h] = sum_of_squares(ctx["w"], lo, hi)

        g.add_task(
            f"norm[{h}]",
            norm_part,
            "cpu",
            reads=[part("w", h, halves)],
            writes=[part("partial", h, halves)],
        )

    def factor(ctx):
        ctx["factor"][0] = 1.0 / np.sqrt(ctx["partial"].sum())

    g.add_task("factor", factor, "cpu", reads=["partial"], writes=["factor"])

    def rescale(ctx):
        rescale_k.set_args(ctx.buffer("w"), ctx.buffer("factor"), ctx.buffer("u"), np.int32(n))
        return cl.enqueue_nd_range_kernel(ctx.queue, rescale_k, (n,), None)

    g.add_task("rescale", rescale, "gpu", reads=["w", "factor"], writes=["u"])
    return g


def initial_data(n: int, halves: int = 2, seed: int = 7) -> DataStore:
    rng = np.random.default_rng(seed)
    return DataStore(
        {
            "u": rng.uniform(-1, 1, n).astype(np.float32),
            "w": np.zeros(n, np.float32),
            "partial": np.zeros(halves, np.float64),
            "factor": np.zeros(1, np.float64),
            "counts": np.zeros(16, np.int64),
        }
    )


#: Field length of :func:`build` (the benchmark's size).
BENCH_N = 1 << 18


def build(device, n: int = BENCH_N):
    """``hetsim bench --graph`` entry point: the step graph and its initial data (no
    memory policy: the benchmark attaches the mode's)."""
    return build_graph(device, n), initial_data(n)


def reference(device, n: int = BENCH_N):
    """``hetsim bench --reference`` entry point: one step of the same computation in
    numpy (smooth, normalise, histogram), as a zero-argument function."""
    data = initial_data(n)
    u = data["u"].copy()
    counts = np.zeros(16, np.int64)

    def step() -> None:
        nonlocal u
        histogram(u, counts)
        padded = np.concatenate((u[:1], u, u[-1:]))
        w = 0.25 * padded[:-2] + 0.5 * padded[1:-1] + 0.25 * padded[2:]
        u = (w / np.sqrt(np.sum(w.astype(np.float64) ** 2))).astype(np.float32)

    return step


def main(
    out: str | Path = "out/custom_graph",
    steps: int = 10,
    n: int = 1 << 18,
    cpu_workers: int = 2,
    executor=None,
):
    """Run the graph and write ``<out>/timeline.json``; returns (data, timeline)."""
    device = open_device()
    data = initial_data(n)
    # the device's default mode: zero-copy (SVM or mapped buffers) where its memory is
    # unified, explicit copies on a discrete GPU
    data.attach(policy_for(resolve_mode(None, device)[0], device))
    graph = build_graph(device, n)
    recorder = Recorder()
    if executor is None:
        executor = ThreadedExecutor(cpu_workers=cpu_workers, device=device, observer=recorder)
    else:
        executor = executor(device=device, observer=recorder)
    executor.run(graph, data, steps=steps)
    timeline = recorder.timeline()
    path = timeline.save(Path(out) / "timeline.json")
    return data, timeline, path


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--n", type=int, default=1 << 18, help="field length")
    parser.add_argument("--cpu-workers", type=int, default=2)
    parser.add_argument("--out", default="out/custom_graph")
    args = parser.parse_args()
    data, timeline, path = main(args.out, args.steps, args.n, args.cpu_workers)
    print(f"{len(timeline.events)} events on lanes {', '.join(timeline.lanes)}; wrote {path}")
    print(
        f"norm after {args.steps} steps: {float(np.sqrt((data['u'].astype(float) ** 2).sum())):.6f}"
    )
