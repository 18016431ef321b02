"""What several sections share: progress lines, a recorded run of the paper scene, timing
a simulation's steps, and what a block of steps cost the process in CPU time."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from profiles.stats import median
from taskgraph import AfterStep

from ..config import SuiteConfig

_T = TypeVar("_T")


@dataclass(frozen=True)
class BlockUse:
    """What one block of ``steps`` steps cost: ``wall_s`` seconds of wall time and
    ``cpu_s`` seconds of CPU time of the whole process (every thread: workers, the
    control thread, the OpenCL CPU device's and numba's threads, spinning included)."""

    steps: int
    wall_s: float
    cpu_s: float

    @property
    def cpu_ms_per_step(self) -> float:
        """CPU time a step took, over all threads (ms)."""
        return self.cpu_s * 1e3 / self.steps

    @property
    def wall_ms_per_step(self) -> float:
        """The block's wall time over its steps (ms): its mean step."""
        return self.wall_s * 1e3 / self.steps

    def cores_busy(self, cores: int) -> float:
        """The fraction of ``cores`` the process kept busy over the block (0 to 1, more
        when other work ran on the cores than the affinity mask says)."""
        return self.cpu_s / (self.wall_s * cores) if self.wall_s > 0 else 0.0


def with_use(block: Callable[[], _T], steps: int) -> tuple[_T, BlockUse]:
    """Run ``block`` (which runs ``steps`` steps) and return its result with what it cost
    (:class:`BlockUse`: ``time.perf_counter`` and ``time.process_time`` around it)."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    result = block()
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    return result, BlockUse(steps, wall, cpu)


def work_and_packing(
    blocks: list[BlockUse], reference: list[BlockUse], cores: int
) -> dict[str, float]:
    """A step's time over a reference's, split into how much CPU work each step needs and
    how well the cores are kept busy, from blocks measured in rounds (``blocks[i]`` beside
    ``reference[i]``). Per round the identity holds exactly::

        step / reference = (CPU per step / reference's) x (reference's cores busy / step's)

    Returns medians over the rounds: ``step_per_reference`` (mean steps),
    ``cpu_per_reference``, ``cores_busy`` and ``reference_cores_busy`` (fractions of
    ``cores``), and ``packed_per_reference``: the ratio the step's CPU work would give if it
    kept every core busy, its CPU per step over ``cores``, over the reference's mean step
    (no schedule of that work does better while the reference runs as it did).
    Raises ``ValueError`` for no rounds or lists of different lengths."""
    if not blocks or len(blocks) != len(reference):
        raise ValueError(
            f"work_and_packing needs one reference block per block, got {len(blocks)} "
            f"and {len(reference)}"
        )
    pairs = list(zip(blocks, reference, strict=True))
    return {
        "step_per_reference": median([b.wall_ms_per_step / r.wall_ms_per_step for b, r in pairs]),
        "cpu_per_reference": median([b.cpu_ms_per_step / r.cpu_ms_per_step for b, r in pairs]),
        "cores_busy": median([b.cores_busy(cores) for b in blocks]),
        "reference_cores_busy": median([r.cores_busy(cores) for r in reference]),
        "packed_per_reference": median(
            [b.cpu_ms_per_step / cores / r.wall_ms_per_step for b, r in pairs]
        ),
    }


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
