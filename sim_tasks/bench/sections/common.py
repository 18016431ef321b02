"""What several sections share: progress lines and timing a simulation's steps."""

from __future__ import annotations

import time
from collections.abc import Callable

from taskgraph import AfterStep


def log(progress: Callable[[str], None] | None, text: str) -> None:
    if progress is not None:
        progress(text)


def step_periods(sim, steps: int, observer=None) -> list[float]:
    """Run ``steps`` steps; the wall time (ms) from each step's end to the next one's."""
    stamps: list[int] = []
    stamp = AfterStep(lambda _s: stamps.append(time.perf_counter_ns()))
    sim.run(steps, observer=[stamp] if observer is None else [observer, stamp])
    return [(b - a) * 1e-6 for a, b in zip(stamps, stamps[1:], strict=False)]
