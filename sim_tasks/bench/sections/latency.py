"""The ``latency`` section: the wake-up latency of the paper scene (shared memory) and what
the threaded executor's ``release`` does to it and to the step.

``paper_repeats`` rounds, each a block of the hand-written numba reference step and then
one ``paper_steps`` run per release (:data:`RELEASES`, the order rotated each round so
that the machine's drift hits both alike), each run followed by a reference block. Per
release: the median step (ms), the wake-up latency (:data:`profiles.kinds.WAKE_UP_CAUSE`)
per step on the control thread and on the workers, its share of the mean step and the
share of the wake-ups on the steps' critical paths (:func:`latency_of`), and the step
over the reference (the in-run ratio rule, :func:`sim_tasks.bench.figures.best_ratio`);
and each early release's median step over the default's (``wait``) in the same round
(median and range over rounds).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from profiles.stats import median

from ..config import SuiteConfig
from ..figures import FRACTION_ABS, RATIO_FACTOR, best_ratio, figure, low
from ..reference import Reference
from .common import log, run_paper

#: The critical path's causes (profiles.stats.PATH_CAUSES) that are wake-up latency.
PATH_WAKE_UPS = ("worker wake-up", "control-thread wake-up")

#: The releases compared, the executor's default first (taskgraph.threaded.RELEASES).
RELEASES = ("wait", "callback", "waiter")


@contextmanager
def threaded_options(**options: Any) -> Iterator[None]:
    """Run the simulations started inside with ``ThreadedExecutor(..., **options)``
    (``release``, ``wait_first``): the simulation builds its executor per run, so this
    swaps the class it builds for one with these keyword arguments."""
    import sim_tasks.model.simulation as simulation

    saved = simulation.ThreadedExecutor
    setattr(simulation, "ThreadedExecutor", functools.partial(saved, **options))  # noqa: B010
    try:
        yield
    finally:
        setattr(simulation, "ThreadedExecutor", saved)  # noqa: B010


def latency_of(timeline, skip: int) -> dict[str, Any]:
    """A recorded run's step and wake-up latency over its steps from ``skip``: ``step_ms``
    (median), ``mean_ms``, ``control_ms`` and ``workers_ms`` (wake-up latency per step on
    the control thread, and summed over the workers), ``share`` ((control + workers) /
    mean step: the lanes' time lost to late wake-ups, as a fraction of the step),
    ``path_ms`` and ``path_share`` (the worker and control-thread wake-ups on each
    step's complete critical path, :func:`profiles.critical_path.complete_critical_path`: mean
    ms per step, and over the mean step: what the wake-ups cost the step itself), and
    ``steps_ms`` (every step's time, for the in-run ratio)."""
    from profiles.critical_path import complete_critical_path
    from profiles.kinds import WAKE_UP_CAUSE
    from profiles.stats import idle_by_cause, measured_steps

    steps = [(end - start) * 1e-6 for _, start, end in measured_steps(timeline, skip)]
    idle = idle_by_cause(timeline, skip)
    roles = timeline.run.lane_roles
    control = sum(v.get(WAKE_UP_CAUSE, 0.0) for k, v in idle.items() if roles.get(k) == "control")
    workers = sum(v.get(WAKE_UP_CAUSE, 0.0) for k, v in idle.items() if roles.get(k) == "worker")
    mean = sum(steps) / len(steps) if steps else float("nan")
    on_path = []
    for step, _, _ in measured_steps(timeline, skip):
        by_cause = complete_critical_path(timeline, step)["ms_by_cause"]
        on_path.append(sum(by_cause.get(c, 0.0) for c in PATH_WAKE_UPS))
    path = sum(on_path) / len(on_path) if on_path else float("nan")
    return {
        "step_ms": median(steps),
        "mean_ms": mean,
        "control_ms": control,
        "workers_ms": workers,
        "share": (control + workers) / mean if steps else float("nan"),
        "path_ms": path,
        "path_share": path / mean if steps else float("nan"),
        "steps_ms": steps,
    }


def bench_latency(config: SuiteConfig, device: Any, progress=None) -> tuple[dict, dict]:
    """Wake-up latency and step per release, interleaved with the reference (module
    docstring)."""
    from sim_tasks.model.scene import load_scene

    scene = load_scene(config.paper_scene)
    mode = "shared"
    if device is not None and not device.zero_copy:
        from taskgraph.memory import shared_refusal

        return {"skipped": shared_refusal(device)}, {}
    reference = Reference(scene)
    log(progress, f"latency: {config.paper_repeats} rounds of {', '.join(RELEASES)}")
    ref_blocks = [low(reference.sample(config.reference_steps))]
    runs: dict[str, list[dict[str, Any]]] = {r: [] for r in RELEASES}
    for round_ in range(config.paper_repeats):
        k = round_ % len(RELEASES)
        for release in RELEASES[k:] + RELEASES[:k]:
            with threaded_options(release=release):
                result = run_paper(scene, config, mode, device)
            runs[release].append(latency_of(result.timeline, result.summary["warmup_steps"]))
            ref_blocks.append(low(reference.sample(config.reference_steps)))
    section: dict[str, Any] = {
        "scene": scene.name,
        "mode": mode,
        "rounds": config.paper_repeats,
        "steps_per_run": config.paper_steps,
        "reference_blocks_ms": ref_blocks,
    }
    figures: dict[str, Any] = {}
    default = RELEASES[0]
    for release, measured in runs.items():
        gate = release == default
        ratio = best_ratio((low(m["steps_ms"]) for m in measured), ref_blocks)
        shares = [m["share"] for m in measured]
        section[release] = {
            "step_ms": [m["step_ms"] for m in measured],
            "control_wake_up_ms": [m["control_ms"] for m in measured],
            "workers_wake_up_ms": [m["workers_ms"] for m in measured],
            "wake_up_share": shares,
            "path_wake_up_share": [m["path_share"] for m in measured],
            "step_per_reference": ratio,
        }
        p = f"latency.{release}"
        figures[f"{p}.wake_up_share"] = figure(
            median(shares),
            "1",
            "fraction" if gate else "info",
            abs_tol=FRACTION_ABS,
            note="wake-up latency of every lane per step / mean step (median over runs)",
        )
        figures[f"{p}.path_wake_up_share"] = figure(
            median(m["path_share"] for m in measured),
            "1",
            "fraction" if gate else "info",
            abs_tol=FRACTION_ABS,
            note="wake-ups on each step's critical path / mean step (median over runs)",
        )
        figures[f"{p}.control_wake_up_ms"] = figure(
            median(m["control_ms"] for m in measured), "ms", "info"
        )
        figures[f"{p}.workers_wake_up_ms"] = figure(
            median(m["workers_ms"] for m in measured), "ms", "info"
        )
        figures[f"{p}.step_ms"] = figure(median(m["step_ms"] for m in measured), "ms", "info")
        figures[f"{p}.step_per_reference"] = figure(
            ratio,
            "1",
            "ratio" if gate else "info",
            factor=RATIO_FACTOR,
            note="best run / best reference block (lower quartiles of their steps)",
        )
    for other in RELEASES[1:]:
        paired = [
            a["step_ms"] / b["step_ms"] for a, b in zip(runs[other], runs[default], strict=True)
        ]
        section[f"{other}_over_{default}"] = {
            "median": median(paired),
            "min": min(paired),
            "max": max(paired),
        }
        figures[f"latency.{other}_over_{default}_step"] = figure(
            median(paired),
            "1",
            "info",
            note=f"median step with release={other} / release={default}, paired per round "
            f"(range {min(paired):.3f}..{max(paired):.3f})",
        )
    return section, figures
