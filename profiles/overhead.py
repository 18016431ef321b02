"""The scheduler overhead measurement: what the scheduler and the recording cost per task.

Runs graphs of empty tasks, so that everything measured is overhead:

* ``cpu-wide``: W independent empty CPU tasks a step, on K workers;
* ``cpu-chain``: W empty CPU tasks in a chain (every task is a hand-over);
* ``gpu-chain``: W empty OpenCL kernel tasks in a chain on the control thread, the
  enqueue included, with one wait at the end of the step;
* ``ping-pong``: W tasks alternating GPU kernel and CPU task, so that every GPU task is
  waited on (enqueue, finish, hand-over to a worker and back): the worst case;

each with the recording on (a :class:`~profiles.Recorder`) and off. A figure is the
median over ``repeats`` runs of (wall time of the steps after a warm-up step) /
(tasks run); setting up a run (validation, planning, threads) is not included.

:func:`measure` runs every case; ``hetsim bench --only overhead`` runs it as the suite's
``overhead`` section (:mod:`sim_tasks.bench.sections.overhead`), beside a Python
reference, and reports and compares its figures.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from taskgraph import (
    AfterStep,
    DataStore,
    TaskGraph,
    ThreadedExecutor,
    open_device,
    policy_for,
    resolve_mode,
)

from .recorder import Recorder

EMPTY_KERNEL = "__kernel void empty(__global int* a) { }"


def _noop(ctx) -> None:
    return None


def cpu_graph(width: int, chain: bool) -> TaskGraph:
    g = TaskGraph("cpu-chain" if chain else "cpu-wide")
    for i in range(width):
        if chain:
            g.add_task(f"t{i}", _noop, "cpu", reads=["x"] if i else [], writes=["x"])
        else:
            g.add_task(f"t{i}", _noop, "cpu", writes=[f"x{i}"])
    return g


def gpu_graph(device, width: int) -> TaskGraph:
    import pyopencl as cl

    kernel = cl.Kernel(cl.Program(device.context, EMPTY_KERNEL).build(), "empty")
    g = TaskGraph("gpu-chain")

    def enqueue(ctx):
        kernel.set_arg(0, ctx.buffer("x"))
        return cl.enqueue_nd_range_kernel(ctx.queue, kernel, (1,), None)

    for i in range(width):
        g.add_task(f"k{i}", enqueue, "gpu", reads=["x"] if i else [], writes=["x"])
    return g


def ping_pong_graph(device, width: int) -> TaskGraph:
    g = gpu_graph(device, 0)
    g.name = "ping-pong"
    enqueue = gpu_graph(device, 1)["k0"].fn
    for i in range(width):
        if i % 2:
            g.add_task(f"c{i}", _noop, "cpu", reads=["x"], writes=["x"])
        else:
            g.add_task(f"k{i}", enqueue, "gpu", reads=["x"] if i else [], writes=["x"])
    return g


def per_task_us(graph, data, device, workers, steps, recording, repeats) -> float:
    """Median over ``repeats`` runs of the time per task between the end of the first
    (warm-up) step and the end of the last; run set-up is left out."""
    samples = []
    for _ in range(repeats):
        ends: list[float] = []

        def mark_end(_step: int, ends: list[float] = ends) -> None:
            ends.append(time.perf_counter())

        observers = [Recorder(), AfterStep(mark_end)] if recording else [AfterStep(mark_end)]
        ex = ThreadedExecutor(workers, device, observers)
        ex.run(graph, data, steps=steps + 1)
        samples.append((ends[-1] - ends[0]) / (steps * len(graph)) * 1e6)
    return statistics.median(samples)


def measure(width=200, steps=20, repeats=7, workers=1) -> dict[str, Any]:
    """us per task under ``"<case>/recorded"`` and ``"<case>/unrecorded"`` (floats), and
    the device's name under ``"device"``."""
    device = open_device()
    gpu_data = DataStore({"x": np.zeros(1, np.int32)})
    gpu_data.attach(policy_for(resolve_mode(None, device)[0], device))
    wide = cpu_graph(width, chain=False)
    cases = {
        "cpu-wide": (wide, DataStore({h: np.zeros(1) for h in wide.handles()}), None),
        "cpu-chain": (cpu_graph(width, chain=True), DataStore({"x": np.zeros(1)}), None),
        "gpu-chain": (gpu_graph(device, width), gpu_data, device),
        "ping-pong": (ping_pong_graph(device, width), gpu_data, device),
    }
    out: dict[str, Any] = {}
    for name, (graph, data, dev) in cases.items():
        for recording in (False, True):
            key = f"{name}/{'recorded' if recording else 'unrecorded'}"
            out[key] = per_task_us(graph, data, dev, workers, steps, recording, repeats)
    out["device"] = device.name
    return out
