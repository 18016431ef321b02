"""The bench's ``placement`` section (``sim_tasks.bench.sections.placement``) on the pile
scene: its figures and gates, the placements it records, the target row and the report
lines. Nothing here asserts a time or a ratio's value."""

import dataclasses

import pytest

from sim_tasks.bench.config import QUICK
from sim_tasks.bench.figures import TARGET_PLACED_RATIO
from sim_tasks.bench.report import format_results
from sim_tasks.bench.sections.placement import PLACED_FACTOR
from sim_tasks.bench.suite import SECTIONS, run_suite
from sim_tasks.model.phases import PLACEABLE_PHASES

pytestmark = pytest.mark.timeout(300)

TINY = dataclasses.replace(
    QUICK,
    name="tiny",
    paper_scene="pile",
    modes=("shared", "copy"),
    cpu_workers=2,
    paper_steps=5,
    paper_repeats=2,
    reference_steps=3,
)


def test_the_placement_section_measures_hand_and_chosen_against_the_reference(device):
    assert "placement" in SECTIONS
    results = run_suite(TINY, sections=["placement"], device=device)
    figs, section = results["figures"], results["placement"]
    for mode in TINY.modes:
        over_hand = figs[f"paper.{mode}.placed_over_hand"]
        assert over_hand["kind"] == "ratio" and over_hand["better"] == "lower"
        assert over_hand["gate"]["factor"] == PLACED_FACTOR and over_hand["value"] > 0
        assert figs[f"paper.{mode}.placed_step_per_reference"]["kind"] == "ratio"
        sec = section[mode]
        assert sec["hand"] == PLACEABLE_PHASES and set(sec["placed"]) == set(PLACEABLE_PHASES)
        assert sec["placed_is_hand"] == (sec["placed"] == sec["hand"]) and sec["reason"]
        for label in ("hand", "placed", "reference"):
            assert len(sec["blocks_ms"][label]) == TINY.paper_repeats
        assert sec["predicted_ms"]["hand"] > 0 and sec["candidates"]
        for label in ("hand", "placed", "reference"):
            assert len(sec["cpu_ms_per_step"][label]) == TINY.paper_repeats
            assert all(v > 0 for v in sec["wall_ms_per_step"][label])
        split = sec["work_and_packing"]
        for name in (
            "placed_cpu_per_reference",
            "placed_cores_busy",
            "reference_cores_busy",
            "placed_packed_per_reference",
        ):
            fig = figs[f"paper.{mode}.{name}"]
            assert fig["kind"] == "info" and fig["gate"] is None and fig["value"] >= 0
        assert figs[f"paper.{mode}.placed_cores_busy"]["value"] == split["cores_busy"]
    target = results["targets"][-1]
    assert target["figure"] == "paper.shared.placed_step_per_reference"
    assert target["limit"] == TARGET_PLACED_RATIO and target["met"] in (True, False)
    text = format_results(results)
    assert "placement (pile, 2 worker(s))" in text and "chosen/hand" in text
    assert "(mean steps) = CPU per step x" in text and "with every core busy" in text
