"""Running the suite: :data:`SECTIONS` in the order they run, and :func:`run_suite`,
which runs them and assembles the results document (:mod:`sim_tasks.bench.results`)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable
from typing import Any

from .config import QUICK, SuiteConfig
from .environment import LoadMeter, machine_info
from .figures import targets
from .results import results_header
from .sections.accuracy import bench_accuracy
from .sections.latency import bench_latency
from .sections.overhead import bench_overhead
from .sections.paper import bench_paper
from .sections.placement import bench_placement
from .sections.recording import bench_recording
from .sections.replay import bench_replay
from .sections.scaling import bench_scaling

SECTIONS = (
    "paper",
    "placement",
    "latency",
    "recording",
    "overhead",
    "scaling",
    "accuracy",
    "replay",
)


SECTION_FUNCTIONS = {
    "paper": bench_paper,
    "placement": bench_placement,
    "latency": bench_latency,
    "recording": bench_recording,
    "overhead": bench_overhead,
    "scaling": bench_scaling,
    "accuracy": bench_accuracy,
    "replay": bench_replay,
}


def run_suite(
    config: SuiteConfig = QUICK,
    sections: Iterable[str] | None = None,
    device: Any = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the suite (or the named ``sections``) and return the results document.

    ``device`` defaults to :func:`taskgraph.open_device` with PoCL given every core (set
    before PoCL loads, as ``hetsim run`` does; a cap already in the environment is kept).
    """
    from sim_tasks.app.runner import open_run_device

    chosen = list(SECTIONS if sections is None else sections)
    unknown = [s for s in chosen if s not in SECTION_FUNCTIONS]
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; the sections are {list(SECTIONS)}")
    if device is None:
        device = open_run_device()
    t0 = time.perf_counter()
    results = results_header(config.name, dataclasses.asdict(config), chosen)
    figures: dict[str, Any] = {}
    section_s: dict[str, float | None] = {}
    load: dict[str, dict] = {}
    for name in SECTIONS:
        if name not in chosen:
            continue
        meter = LoadMeter()
        section, figs = SECTION_FUNCTIONS[name](config, device, progress)
        load[name] = meter.read()
        section_s[name] = load[name].get("wall_s")
        results[name] = section
        figures.update(figs)
    results["machine"] = machine_info(device)  # after the sections: numba's layer is known
    results["figures"] = figures
    results["targets"] = targets(results)
    results["section_s"] = section_s
    results["load"] = load
    results["wall_s"] = time.perf_counter() - t0
    return results
