"""The whole benchmark suite on tiny sizes (``sim_tasks.bench.suite``): its results
document, its JSON (``sim_tasks.bench.results``) and ``hetsim bench``'s comparison with a
baseline, end to end."""

import copy
import dataclasses
import json

import pytest
from test_bench_results import HEADER_KEYS

from sim_tasks.app.cli import main as hetsim
from sim_tasks.bench.config import QUICK
from sim_tasks.bench.figures import (
    REPLAY_FACTOR,
    REPLAY_TOLERANCE,
    TARGET_SMALL_RATIO,
    TARGET_STEP_MS,
)
from sim_tasks.bench.report import format_results
from sim_tasks.bench.results import FORMAT, compare, load_results, save_results
from sim_tasks.bench.suite import SECTIONS, run_suite

pytestmark = pytest.mark.timeout(300)


#: The keys after the sections, in order.
TAIL_KEYS = ["machine", "figures", "targets", "section_s", "load", "wall_s"]

#: Every section, on sizes that run in seconds: the "pile" preset stands in for the paper.
TINY = dataclasses.replace(
    QUICK,
    name="tiny",
    paper_scene="pile",
    paper_steps=6,
    paper_repeats=2,
    reference_steps=3,
    recording_blocks=1,
    recording_block_steps=5,
    overhead_width=5,
    overhead_steps=2,
    overhead_repeats=1,
    overhead_rounds=1,
    scaling_counts=(400, 1600),
    scaling_ratio_count=1600,
    scaling_block_s=0.01,
    scaling_blocks=2,
    scaling_min_steps=3,
    scaling_max_steps=4,
    impact_restitutions=(0.5,),
    gas_side=6,
    gas_steps=30,
    gas_samples=3,
    gas_precisions=("float32",),
    replay_small=2000,
    replay_large=20,
    replay_steps=6,
    replay_rounds=2,
)


@pytest.fixture(scope="module")
def results(device):
    return run_suite(TINY, device=device)


@pytest.fixture()
def saved(results, tmp_path):
    path = tmp_path / "base.json"
    save_results(results, path)
    return path


def run_cli(argv, capsys):
    code = hetsim(["bench", "--quiet", *argv])
    out = capsys.readouterr()
    return code, out.out + out.err


def planted(saved, tmp_path, name, change):
    """A copy of the saved results with figure ``name``'s value changed by ``change``."""
    data = json.loads(saved.read_text())
    data["figures"][name]["value"] = change(data["figures"][name]["value"])
    path = tmp_path / "new.json"
    path.write_text(json.dumps(data))
    return path


# -- the results document ----------------------------------------------------------------
@pytest.mark.slow
def test_results_carry_machine_versions_commit_and_every_section(results, device):
    assert results["format"] == FORMAT and results["suite"] == "tiny"
    assert list(results) == [*HEADER_KEYS, *SECTIONS, *TAIL_KEYS]  # results_header first
    m = results["machine"]
    assert m["cpu_model"] and m["cores"] >= 1 and m["opencl_device"]
    for pkg in ("numpy", "numba", "pyopencl", "hetsim"):
        assert results["versions"][pkg]
    assert set(results["git"]) == {"commit", "branch", "dirty"}
    assert results["git"]["commit"] is None or len(results["git"]["commit"]) == 40
    assert set(results["sections_run"]) == set(SECTIONS)
    assert set(results["load"]) == set(SECTIONS)
    figs = results["figures"]
    # which modes ran and through what follows the device's memory, not PoCL's
    zero_copy, svm = device.zero_copy, device.fine_grain_svm
    modes = ("shared", "mapped", "copy") if zero_copy else ("mapped", "copy")
    for mode in modes:
        for key in (
            "step_ms",
            "step_p10_ms",
            "step_p90_ms",
            "period_ms",
            "reference_ms",
            "step_per_reference",
            "launches.kernels_per_step",
            "launches.enqueue_us_per_kernel",
            "overhead.sched_fraction",
            "overhead.nonwork_fraction",
        ):
            assert f"paper.{mode}.{key}" in figs, (mode, key)
        assert figs[f"paper.{mode}.phase.collide_ss_ms"]["value"] > 0
        assert figs[f"paper.{mode}.phase.collide_ss_per_reference"]["value"] > 0
    memory = {mode: results["paper"][mode]["memory"] for mode in modes}
    assert memory == {"mapped": "mapped", "copy": "copy"} | (
        {"shared": "svm" if svm else "mapped"} if zero_copy else {}
    )
    if not zero_copy:
        assert "no host-unified memory" in results["paper"]["shared"]["skipped"]
    elif svm:
        assert figs["paper.shared.launches.maps_per_step"]["value"] == 0
    assert figs["paper.mapped.launches.maps_per_step"]["value"] > 0
    assert figs["paper.copy.launches.copies_per_step"]["value"] > 0
    # grid: on a CPU device count, 2 scan kernels and scatter; on a GPU count, 2 scan
    # kernels, scatter and the in-cell sort; collision, guard's minima, integration (the
    # double-buffered state needs no copy kernel)
    from sim_tasks.model.stepgraph import DeviceLayout

    grid = 4 if DeviceLayout.of(device).shape == "chunks" else 5
    assert figs["paper.copy.launches.kernels_per_step"]["value"] == grid + 3
    for name in (
        "recording.fraction",
        "recording.model_fraction",
        "overhead.cpu-wide.recorded_us",
        "overhead.gpu-chain.unrecorded_per_python_reference",
        "scaling.n400.hetsim_ms",
        "scaling.n1600.hetsim_per_reference",
        "scaling.hetsim_exponent",
        "scaling.small_step_per_reference",
        "accuracy.binary_e0.5.restitution_error",
        "accuracy.binary_e0.5.contact_time_error",
        "accuracy.gas_float32.energy_drift",
        "accuracy.gas_float32.energy_max_deviation",
    ):
        assert name in figs, name
    assert abs(figs["accuracy.binary_e0.5.restitution_error"]["value"]) < 0.05
    assert abs(figs["accuracy.gas_float32.energy_drift"]["value"]) < 1e-2
    for key in ("shared3", "copy3", "shared1"):
        fig = figs[f"replay.{key}_predicted_over_measured"]
        assert fig["kind"] == "ratio" and fig["better"] == "one"
        assert fig["gate"] == {"factor": REPLAY_FACTOR, "abs": None}
        section = results["replay"]
        pairs = zip(section["predicted_ms"][key], section["measured_ms"][key], strict=True)
        ratios = [p / m for p, m in pairs]
        assert len(ratios) == 2 and fig["value"] == pytest.approx(sum(ratios) / 2)  # median
        assert section[key]["within_tolerance"] == (abs(fig["value"] - 1) <= REPLAY_TOLERANCE)
    assert "15.8 GB/s" in results["replay"]["link_source"]  # a shared run fits no link
    repeat = results["replay"]["repeat"]
    for key in results["replay"]["runs_ms"]:  # each run measured again in its round
        assert len(results["replay"]["repeat_ms"][key]) == len(repeat["ratios"][key]) == 2
        assert figs[f"replay.{key}_repeat_over_first"]["kind"] == "info"
    assert figs["replay.repeat_spread"]["value"] == repeat["spread"] >= 1
    targets = {t["figure"]: t for t in results["targets"]}
    assert targets["paper.shared.step_ms"]["limit"] == TARGET_STEP_MS
    assert targets["scaling.small_step_per_reference"]["limit"] == TARGET_SMALL_RATIO
    assert targets["paper.shared.overhead.sched_fraction"]["met"] in (True, False)
    text = format_results(results)
    assert "targets" in text and "exponent" in text and "launches/step" in text
    assert "predicted / measured" in text and "copy3" in text


@pytest.mark.slow
def test_results_survive_json(results, tmp_path):
    path = save_results(results, tmp_path / "r.json")
    loaded = load_results(path)
    assert loaded["figures"].keys() == results["figures"].keys()
    json.loads(path.read_text())  # strict JSON: no NaN


@pytest.mark.slow
def test_timing_gates_are_in_run_ratios_or_wide_factors(results):
    for name, fig in results["figures"].items():
        gate = fig["gate"]
        if fig["unit"] in ("ms", "us", "ns") and gate is not None:
            assert fig["kind"] == "time", name
            assert gate["factor"] >= 2.0, name  # absolute times: a wide factor only
        if fig["kind"] == "ratio" and gate is not None:
            assert gate["factor"] is not None and gate["factor"] <= 2.0, name
        if fig["kind"] == "accuracy":
            assert gate["factor"] is None and gate["abs"] <= 1e-3, name


# -- comparison -----------------------------------------------------------------------------
@pytest.mark.slow
def test_baseline_against_itself_passes(saved, capsys):
    code, out = run_cli(["--results", str(saved), "--baseline", str(saved)], capsys)
    assert code == 0, out
    assert "no regression" in out


@pytest.mark.slow
def test_planted_ratio_regression_fails_and_names_the_figure(saved, tmp_path, capsys):
    name = "paper.shared.step_per_reference"
    new = planted(saved, tmp_path, name, lambda v: v * 1.6)
    code, out = run_cli(["--results", str(new), "--baseline", str(saved)], capsys)
    assert code == 1
    assert "REGRESSED" in out and name in out


@pytest.mark.slow
def test_planted_accuracy_regression_fails(saved, tmp_path, capsys):
    name = "accuracy.binary_e0.5.restitution_error"
    new = planted(saved, tmp_path, name, lambda v: v - 0.01 if v < 0 else v + 0.01)
    code, out = run_cli(["--results", str(new), "--baseline", str(saved)], capsys)
    assert code == 1 and name in out.split("REGRESSED:")[1]


@pytest.mark.slow
def test_absolute_times_use_a_wide_factor_and_only_on_the_same_machine(saved, tmp_path, capsys):
    name = "paper.shared.step_ms"
    slower = planted(saved, tmp_path, name, lambda v: v * 1.8)  # a busy machine, say
    assert run_cli(["--results", str(slower), "--baseline", str(saved)], capsys)[0] == 0
    much = planted(saved, tmp_path, name, lambda v: v * 3.0)
    code, out = run_cli(["--results", str(much), "--baseline", str(saved)], capsys)
    assert code == 1 and name in out
    data = json.loads(much.read_text())
    data["machine"]["cpu_model"] = "another CPU"
    much.write_text(json.dumps(data))
    code, out = run_cli(["--results", str(much), "--baseline", str(saved)], capsys)
    assert code == 0 and "machines differ" in out


@pytest.mark.slow
def test_a_uniformly_slower_machine_keeps_the_ratios(results):
    """Every time doubles (a slower machine): the in-run ratios do not move, so nothing
    gated tightly regresses."""
    slow = copy.deepcopy(results)
    for fig in slow["figures"].values():
        if fig["kind"] == "time" and fig["value"] is not None:
            fig["value"] *= 2.0
    comparison = compare(results, slow)
    assert not comparison.regressions
    ratios = [r for r in comparison.rows if results["figures"][r["figure"]]["kind"] == "ratio"]
    assert ratios and all(r["verdict"] in ("ok", "info") for r in ratios)
