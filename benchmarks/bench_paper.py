"""asv benchmarks of the paper scene: ``hetsim bench``'s paper and recording sections.

``PaperStep.time_steps`` times a few steps with the recording off (any commit with a
``Simulation``); ``PaperFigures`` runs the suite's paper section once (``setup_cache``)
and each ``track_*`` returns one of its figures: step and phase times (ms), their ratios
to the hand-written numba step measured in the same run, device commands per step, the
enqueue cost per kernel (us), the scheduler's and the recording's share of the step.
"""

import dataclasses
import math

from ._common import device, suite

#: Sizes of the runs; the tests shrink them. ``scene`` is a preset or a TOML file.
SIZES = {
    "scene": "paper",
    "timed_steps": 5,
    "steps": 120,
    "repeats": 2,
    "reference_steps": 15,
    "recording_blocks": 1,
    "recording_block_steps": 40,
}
#: ``mapped`` (zero-copy through map commands) exists from the commit that made ``shared``
#: use fine-grained SVM; older commits skip it.
MODES = ["shared", "mapped", "copy"]


def _value(figures, name):
    value = figures.get(name)
    return math.nan if value is None else float(value)


class PaperStep:
    """Wall time of ``SIZES["timed_steps"]`` steps of the paper scene, recording off."""

    params = MODES
    param_names = ["mode"]
    number = 1
    repeat = 5
    warmup_time = 0.0
    timeout = 300

    def setup(self, mode):
        try:
            from sim_tasks.model.scene import load_scene
            from sim_tasks.model.simulation import MODES as known
            from sim_tasks.model.simulation import Simulation
        except ImportError as exc:  # pragma: no cover - a very old commit
            raise NotImplementedError(str(exc)) from exc
        if mode not in known:
            raise NotImplementedError(f"this commit has no memory mode {mode!r}")
        self.sim = Simulation(load_scene(SIZES["scene"]), None, device(), mode)
        self.sim.run(2)  # first-time set-up

    def time_steps(self, mode):
        self.sim.run(SIZES["timed_steps"])


class PaperFigures:
    """Figures of the suite's paper section, per memory mode (one run for all of them)."""

    params = MODES
    param_names = ["mode"]
    timeout = 900

    def setup_cache(self):
        bs = suite()
        from sim_tasks.model.simulation import MODES as known

        config = dataclasses.replace(
            bs.QUICK,
            paper_scene=SIZES["scene"],
            modes=tuple(m for m in MODES if m in known),
            paper_steps=SIZES["steps"],
            paper_repeats=SIZES["repeats"],
            reference_steps=SIZES["reference_steps"],
        )
        _, figures = bs.bench_paper(config, device())
        return {name: fig["value"] for name, fig in figures.items()}


#: (attribute, figure name with {mode}, unit) of PaperFigures' track_* benchmarks.
PAPER_TRACKS = [
    ("track_step_ms", "paper.{mode}.step_ms", "ms"),
    ("track_period_ms", "paper.{mode}.period_ms", "ms"),
    ("track_reference_ms", "paper.{mode}.reference_ms", "ms"),
    ("track_step_per_reference", "paper.{mode}.step_per_reference", "ratio"),
    ("track_phase_build_grid_ms", "paper.{mode}.phase.build_grid_ms", "ms"),
    ("track_phase_collide_ss_ms", "paper.{mode}.phase.collide_ss_ms", "ms"),
    ("track_phase_integrate_small_ms", "paper.{mode}.phase.integrate_small_ms", "ms"),
    ("track_phase_collide_ls_ms", "paper.{mode}.phase.collide_ls[0]_ms", "ms"),
    ("track_phase_zsort_keys_ms", "paper.{mode}.phase.zsort_keys[0]_ms", "ms"),
    (
        "track_phase_collide_ss_per_reference",
        "paper.{mode}.phase.collide_ss_per_reference",
        "ratio",
    ),
    (
        "track_phase_build_grid_per_reference",
        "paper.{mode}.phase.build_grid_per_reference",
        "ratio",
    ),
    ("track_kernel_launches_per_step", "paper.{mode}.launches.kernels_per_step", "launches"),
    ("track_map_commands_per_step", "paper.{mode}.launches.maps_per_step", "commands"),
    ("track_copy_commands_per_step", "paper.{mode}.launches.copies_per_step", "commands"),
    ("track_enqueue_kernels_ms", "paper.{mode}.launches.enqueue_kernels_ms", "ms"),
    ("track_enqueue_us_per_kernel", "paper.{mode}.launches.enqueue_us_per_kernel", "us"),
    ("track_scheduler_fraction", "paper.{mode}.overhead.sched_fraction", "fraction"),
    ("track_nonwork_fraction", "paper.{mode}.overhead.nonwork_fraction", "fraction"),
    ("track_interstep_gap_ms", "paper.{mode}.overhead.interstep_gap_ms", "ms"),
]


def _mode_track(attr, template, unit):
    def track(self, figures, mode):
        return _value(figures, template.format(mode=mode))

    track.__name__ = track.__qualname__ = attr
    track.unit = unit
    return track


for _attr, _template, _unit in PAPER_TRACKS:
    setattr(PaperFigures, _attr, _mode_track(_attr, _template, _unit))


class RecordingFigures:
    """The recording's share of the paper scene's shared-memory step (suite section)."""

    timeout = 600

    def setup_cache(self):
        bs = suite()
        config = dataclasses.replace(
            bs.QUICK,
            paper_scene=SIZES["scene"],
            recording_blocks=SIZES["recording_blocks"],
            recording_block_steps=SIZES["recording_block_steps"],
        )
        _, figures = bs.bench_recording(config, device())
        return {name: fig["value"] for name, fig in figures.items()}

    def track_recording_fraction(self, figures):
        return _value(figures, "recording.fraction")

    track_recording_fraction.unit = "fraction"

    def track_recording_model_fraction(self, figures):
        return _value(figures, "recording.model_fraction")

    track_recording_model_fraction.unit = "fraction"

    def track_unrecorded_period_ms(self, figures):
        return _value(figures, "recording.unrecorded_period_ms")

    track_unrecorded_period_ms.unit = "ms"
