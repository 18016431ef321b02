"""The suite's sections on real scenes (``sim_tasks.bench.sections``); every section on
tiny sizes runs in ``test_bench_suite.py``."""

import dataclasses

import pytest

from sim_tasks.bench.config import QUICK
from sim_tasks.bench.sections.paper import bench_paper

pytestmark = pytest.mark.timeout(300)


@pytest.mark.slow
def test_paper_section_on_the_paper_scene(device):
    mode = "shared" if device.zero_copy else "copy"
    config = dataclasses.replace(
        QUICK, modes=(mode,), paper_steps=4, paper_repeats=1, reference_steps=2
    )
    section, figs = bench_paper(config, device)
    assert section["particles"] == [50_000, 512]
    # grid: on a CPU device count, 2 scan kernels and scatter; on a GPU count, 2 scan
    # kernels, scatter and the in-cell sort; collision, guard's minima, integration (the
    # double-buffered state needs no copy kernel)
    from sim_tasks.model.stepgraph import DeviceLayout

    grid = 4 if DeviceLayout.of(device).shape == "chunks" else 5
    assert figs[f"paper.{mode}.launches.kernels_per_step"]["value"] == grid + 3
    assert figs[f"paper.{mode}.reference_ms"]["value"] > 0
    assert section[mode]["critical_path_of_median_step"]
    assert section[mode]["device"] == device.name  # the device it was given


@pytest.mark.slow
def test_latency_section_compares_the_releases_on_the_paper_scene(device):
    import sim_tasks.model.simulation as simulation
    from sim_tasks.bench.sections.latency import RELEASES, bench_latency

    if not device.zero_copy:
        pytest.skip("the latency section runs the shared mode")
    executor_class = simulation.ThreadedExecutor
    config = dataclasses.replace(QUICK, paper_steps=5, paper_repeats=2, reference_steps=2)
    section, figs = bench_latency(config, device)
    assert simulation.ThreadedExecutor is executor_class  # the option is undone
    assert RELEASES == ("wait", "callback", "waiter")  # the executor's default first
    for release in RELEASES:
        assert len(section[release]["step_ms"]) == 2  # one run per round
        share = figs[f"latency.{release}.wake_up_share"]["value"]
        assert 0 <= share < 1
        assert 0 <= figs[f"latency.{release}.path_wake_up_share"]["value"] < 1
        assert figs[f"latency.{release}.step_per_reference"]["value"] > 0
    assert figs["latency.wait.wake_up_share"]["kind"] == "fraction"  # the default: gated
    assert figs["latency.callback.wake_up_share"]["kind"] == "info"
    for release in ("callback", "waiter"):
        paired = section[f"{release}_over_wait"]
        assert paired["min"] <= paired["median"] <= paired["max"]
