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
    # grid: count, 2 scan kernels, scatter, in-cell sort; collision, guard's minima,
    # integration (the double-buffered state needs no copy kernel)
    assert figs[f"paper.{mode}.launches.kernels_per_step"]["value"] == 8
    assert figs[f"paper.{mode}.reference_ms"]["value"] > 0
    assert section[mode]["critical_path_of_median_step"]
    assert section[mode]["device"] == device.name  # the device it was given
