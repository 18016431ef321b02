"""The ``overhead`` section: the scheduler overhead per task from
:func:`profiles.overhead.measure` (graphs of empty tasks), recorded and not, the best of
``overhead_rounds`` calls, each also over a fixed pure-Python workload timed beside it
(:func:`python_reference_us`). ``hetsim bench --only overhead`` runs it alone."""

from __future__ import annotations

import heapq
import statistics
import threading
import time
from typing import Any

from ..config import SuiteConfig
from ..figures import OVERHEAD_RATIO_FACTOR, TIME_FACTOR, figure
from .common import log


def python_reference_us(items: int = 2000, repeats: int = 7) -> float:
    """Time in us per item of a fixed pure-Python workload shaped like a scheduler's
    bookkeeping (a lock, a heap push, a dict update; then the heap pops): the reference
    that scheduler overheads are divided by, median of ``repeats``."""
    samples = []
    for _ in range(repeats):
        lock = threading.Lock()
        heap: list[tuple[int, int, int, str]] = []
        counts: dict[int, int] = {}
        t0 = time.perf_counter_ns()
        for i in range(items):
            with lock:
                heapq.heappush(heap, (i % 7, -i, i, "task"))
                counts[i & 63] = counts.get(i & 63, 0) + 1
        while heap:
            heapq.heappop(heap)
        samples.append((time.perf_counter_ns() - t0) / items * 1e-3)
    return statistics.median(samples)


def bench_overhead(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """Scheduler overhead per task (``profiles.overhead``) and its ratio to a Python
    reference timed beside it."""
    from profiles import overhead

    log(progress, f"scheduler overhead: {config.overhead_width} empty tasks a step")
    refs = [python_reference_us()]
    rounds = []
    for _ in range(max(1, config.overhead_rounds)):
        rounds.append(
            overhead.measure(
                config.overhead_width, config.overhead_steps, config.overhead_repeats, workers=1
            )
        )
        refs.append(python_reference_us())
    ref = min(refs)
    res = {k: min(r[k] for r in rounds) for k in rounds[0] if "/" in k}
    res["device"] = rounds[0].get("device")
    cases = {k: v for k, v in res.items() if "/" in k}
    section = {
        "per_task_us": cases,
        "python_reference_us": ref,
        "width": config.overhead_width,
        "steps": config.overhead_steps,
        "repeats": config.overhead_repeats,
        "rounds": len(rounds),
        "device": res.get("device"),
    }
    figures = {"overhead.python_reference_us": figure(ref, "us", "time", factor=TIME_FACTOR)}
    for key, us in cases.items():
        case, rec = key.split("/")
        name = f"overhead.{case}.{rec}"
        figures[f"{name}_us"] = figure(
            us, "us", "info" if case == "ping-pong" else "time", factor=TIME_FACTOR
        )
        # ping-pong is one OS wake-up per task each way: reported, not gated (it moved
        # by 2.8x between quiet runs here).
        figures[f"{name}_per_python_reference"] = figure(
            us / ref,
            "1",
            "info" if case == "ping-pong" else "ratio",
            factor=OVERHEAD_RATIO_FACTOR,
        )
    for case in sorted({k.split("/")[0] for k in cases}):
        on, off = cases.get(f"{case}/recorded"), cases.get(f"{case}/unrecorded")
        if on is not None and off is not None:
            figures[f"overhead.{case}.recording_us"] = figure(on - off, "us", "info")
    return section, figures
