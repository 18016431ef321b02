"""What several sections share: progress lines, a recorded run of the paper scene, and
timing a simulation's steps."""

from __future__ import annotations

import time
from collections.abc import Callable

from taskgraph import AfterStep

from ..config import SuiteConfig


def log(progress: Callable[[str], None] | None, text: str) -> None:
    if progress is not None:
        progress(text)


def step_periods(sim, steps: int, observer=None) -> list[float]:
    """Run ``steps`` steps; the wall time (ms) from each step's end to the next one's."""
    stamps: list[int] = []
    stamp = AfterStep(lambda _s: stamps.append(time.perf_counter_ns()))
    sim.run(steps, observer=[stamp] if observer is None else [observer, stamp])
    return [(b - a) * 1e-6 for a, b in zip(stamps, stamps[1:], strict=False)]


def run_paper(scene, config: SuiteConfig, mode: str, device):
    """One recorded run of ``scene`` as the paper section runs it: ``config.paper_steps``
    steps on ``config.cpu_workers`` workers in ``mode``, on ``device`` with its PoCL
    thread cap, no progress bar (``sim_tasks.app.runner.RunResult``)."""
    from ...app.runner import run_scene

    return run_scene(
        scene,
        config.paper_steps,
        cpu_workers=config.cpu_workers,
        mode=mode,
        pocl_threads=device.pocl_threads if device is not None else None,
        device_name=device.name if device is not None else None,
        progress=False,
    )
