"""asv benchmarks of the small-disc step against the number of discs N: hetsim's step
and the hand-written numba step (``kernels.numba_dem``) on the same scene, their ratio
measured in one run, and the exponent b of the fit t = a N^b (``hetsim bench``'s scaling
section)."""

import dataclasses
import math

from ._common import device, suite

#: Sizes; the tests shrink them. ``counts`` are the N of the figures' run,
#: ``timed_counts`` those of the time_* benchmarks.
SIZES = {
    "counts": (10_000, 100_000, 1_000_000),
    "ratio_count": 100_000,
    "block_s": 0.3,
    "blocks": 3,
    "timed_counts": [10_000, 100_000, 1_000_000],
    "timed_steps": {10_000: 20, 100_000: 5, 1_000_000: 2},
}


def _steps(n):
    return SIZES["timed_steps"].get(n, 2)


class SmallDiscStep:
    """Wall time of a few hetsim steps of the N-disc scene (recording off)."""

    params = SIZES["timed_counts"]
    param_names = ["discs"]
    number = 1
    repeat = 5
    warmup_time = 0.0
    timeout = 300

    def setup(self, discs):
        from sim_tasks.model.simulation import Simulation

        self.sim = Simulation(suite().scaling_scene(discs), None, device(), "shared")
        self.sim.run(2)

    def time_steps(self, discs):
        self.sim.run(_steps(discs))


class NumbaReferenceStep:
    """Wall time of the same number of hand-written numba steps on the same discs."""

    params = SIZES["timed_counts"]
    param_names = ["discs"]
    number = 1
    repeat = 5
    warmup_time = 0.0
    timeout = 300

    def setup(self, discs):
        bs = suite()
        self.reference = bs.Reference(bs.scaling_scene(discs))

    def time_steps(self, discs):
        self.reference.dem.run(_steps(discs))


class ScalingFigures:
    """The suite's scaling section once; each track_* returns one of its figures."""

    timeout = 900

    def setup_cache(self):
        bs = suite()
        config = dataclasses.replace(
            bs.QUICK,
            scaling_counts=tuple(SIZES["counts"]),
            scaling_ratio_count=SIZES["ratio_count"],
            scaling_block_s=SIZES["block_s"],
            scaling_blocks=SIZES["blocks"],
        )
        _, figures = bs.bench_scaling(config, device())
        return {name: fig["value"] for name, fig in figures.items()}

    def track_hetsim_exponent(self, figures):
        value = figures.get("scaling.hetsim_exponent")
        return math.nan if value is None else value

    track_hetsim_exponent.unit = "exponent"

    def track_small_step_per_reference(self, figures):
        value = figures.get("scaling.small_step_per_reference")
        return math.nan if value is None else value

    track_small_step_per_reference.unit = "ratio"


class ScalingRatio:
    """hetsim's step over the numba step at each N of the figures' run."""

    params = list(SIZES["counts"])
    param_names = ["discs"]
    timeout = 900
    setup_cache = ScalingFigures.setup_cache

    def track_hetsim_per_reference(self, figures, discs):
        value = figures.get(f"scaling.n{discs}.hetsim_per_reference")
        return math.nan if value is None else value

    track_hetsim_per_reference.unit = "ratio"

    def track_hetsim_ns_per_disc(self, figures, discs):
        value = figures.get(f"scaling.n{discs}.hetsim_ns_per_disc")
        return math.nan if value is None else value

    track_hetsim_ns_per_disc.unit = "ns"
