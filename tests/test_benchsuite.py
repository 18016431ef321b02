"""The benchmark suite on tiny sizes: its JSON, its comparison and the asv modules."""

import copy
import dataclasses
import importlib
import json
import math
from pathlib import Path

import pytest

from profiles import Timeline
from profiles.timeline import Event
from sim_tasks import benchsuite as bs

pytestmark = pytest.mark.timeout(300)

REPO = Path(__file__).resolve().parents[1]

#: Every section, on sizes that run in seconds: the "pile" preset stands in for the paper.
TINY = dataclasses.replace(
    bs.QUICK,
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
    return bs.run_suite(TINY, device=device)


@pytest.fixture()
def saved(results, tmp_path):
    path = tmp_path / "base.json"
    bs.save_results(results, path)
    return path


def run_cli(argv, capsys):
    code = bs.main(["--quiet", *argv])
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
    assert results["format"] == bs.FORMAT and results["suite"] == "tiny"
    m = results["machine"]
    assert m["cpu_model"] and m["cores"] >= 1 and m["opencl_device"]
    for pkg in ("numpy", "numba", "pyopencl", "hetsim"):
        assert results["versions"][pkg]
    assert set(results["git"]) == {"commit", "branch", "dirty"}
    assert results["git"]["commit"] is None or len(results["git"]["commit"]) == 40
    assert set(results["sections_run"]) == set(bs.SECTIONS)
    assert set(results["load"]) == set(bs.SECTIONS)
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
    # grid: count, 2 scan kernels, scatter, in-cell sort; collision, guard's minima,
    # integration (the double-buffered state needs no copy kernel)
    assert figs["paper.copy.launches.kernels_per_step"]["value"] == 8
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
        assert fig["gate"] == {"factor": bs.REPLAY_FACTOR, "abs": None}
        section = results["replay"]
        pairs = zip(section["predicted_ms"][key], section["measured_ms"][key], strict=True)
        ratios = [p / m for p, m in pairs]
        assert len(ratios) == 2 and fig["value"] == pytest.approx(sum(ratios) / 2)  # median
        assert section[key]["within_tolerance"] == (abs(fig["value"] - 1) <= bs.REPLAY_TOLERANCE)
    assert "15.8 GB/s" in results["replay"]["link_source"]  # a shared run fits no link
    targets = {t["figure"]: t for t in results["targets"]}
    assert targets["paper.shared.step_ms"]["limit"] == bs.TARGET_STEP_MS
    assert targets["scaling.small_step_per_reference"]["limit"] == bs.TARGET_SMALL_RATIO
    assert targets["paper.shared.overhead.sched_fraction"]["met"] in (True, False)
    text = bs.format_results(results)
    assert "targets" in text and "exponent" in text and "launches/step" in text
    assert "predicted / measured" in text and "copy3" in text


@pytest.mark.slow
def test_results_survive_json(results, tmp_path):
    path = bs.save_results(results, tmp_path / "r.json")
    loaded = bs.load_results(path)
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
    comparison = bs.compare(results, slow)
    assert not comparison.regressions
    ratios = [r for r in comparison.rows if results["figures"][r["figure"]]["kind"] == "ratio"]
    assert ratios and all(r["verdict"] in ("ok", "info") for r in ratios)


def test_gate_verdicts():
    def fig(value, **gate):
        return bs.figure(value, "1", "ratio", **gate)

    assert bs.gate_verdict(fig(1.0), fig(1.2, factor=1.35))[0] == "ok"
    assert bs.gate_verdict(fig(1.0), fig(1.5, factor=1.35)) == ("REGRESSED", "x1.5")
    assert bs.gate_verdict(fig(1.0), fig(0.5, factor=1.35))[0] == "improved"
    # factor and floor: both must be exceeded
    assert bs.gate_verdict(fig(0.01), fig(0.03, factor=1.5, abs_tol=0.05))[0] == "ok"
    acc = bs.figure(-0.010, "1", "accuracy", better="zero", abs_tol=1e-3)
    worse = bs.figure(-0.012, "1", "accuracy", better="zero", abs_tol=1e-3)
    better = bs.figure(0.001, "1", "accuracy", better="zero", abs_tol=1e-3)
    assert bs.gate_verdict(acc, worse)[0] == "REGRESSED"
    assert bs.gate_verdict(acc, better)[0] == "improved"
    # a prediction over a measurement: an error factor max(r, 1/r) grown by the factor
    one = bs.figure(1.05, "1", "ratio", better="one", factor=1.2)
    assert bs.gate_verdict(one, bs.figure(1.2, "1", "ratio", better="one", factor=1.2))[0] == "ok"
    assert bs.gate_verdict(one, bs.figure(1.3, "1", "ratio", better="one", factor=1.2))[0] == (
        "REGRESSED"
    )
    assert bs.gate_verdict(one, bs.figure(0.75, "1", "ratio", better="one", factor=1.2))[0] == (
        "REGRESSED"  # 1 / 0.75 = 1.33, x1.27 of 1.05: under-predicting counts alike
    )
    assert bs.gate_verdict(bs.figure(0.7, "1", "ratio", better="one", factor=1.2), one)[0] == (
        "improved"
    )
    count = bs.figure(12, "count", "count", abs_tol=0)
    assert bs.gate_verdict(count, bs.figure(13, "count", "count", abs_tol=0))[0] == "REGRESSED"
    assert bs.gate_verdict(fig(1.0), bs.figure(5.0, "1", "info"))[0] == "info"
    assert bs.figure(math.nan, "ms", "time")["value"] is None


@pytest.mark.slow
def test_bad_files_and_options_exit_2(saved, tmp_path, capsys):
    assert run_cli(["--results", str(saved)], capsys)[0] == 2
    other = tmp_path / "other.json"
    other.write_text('{"a": 1}')
    code, out = run_cli(["--results", str(saved), "--baseline", str(other)], capsys)
    assert code == 2 and "not a hetsim bench result" in out
    missing = tmp_path / "missing.json"
    assert run_cli(["--results", str(saved), "--baseline", str(missing)], capsys)[0] == 2
    assert run_cli(["--only", "paper,nonsense"], capsys)[0] == 2


def test_cli_parser_plugs_into_subparsers():
    import argparse

    parser = argparse.ArgumentParser(prog="hetsim")
    sub = parser.add_subparsers(dest="command", required=True)
    bs.add_bench_parser(sub)
    args = parser.parse_args(["bench", "--quick", "--json", "x.json", "--baseline", "o.json"])
    assert args.command == "bench" and args.quick and args.json == "x.json"
    assert args.baseline == "o.json" and args.results is None and args.only is None


# -- the timeline analysis -----------------------------------------------------------------
def test_analyse_timeline_on_a_hand_made_step():
    """One 1000 ns step: the device runs two kernels of one task (100-300, 310-500) and a
    map (600-610); a worker computes 400-700; the control thread dispatches 0-80
    (kernels) and 550-590 (the map), waits 80-450 and idles 600-1000; the rest of its time
    (450-550, 590-600) is unrecorded bookkeeping."""
    lanes = ["gpu-control", "cpu-worker-0", "opencl-queue"]
    ev = [
        Event(0, 0, "k", "dispatch", 0, 80),
        Event(0, 0, "k", "wait", 80, 450),
        Event(0, 0, "map:x", "dispatch", 550, 590),
        Event(0, 0, "next", "idle", 600, 1000),
        Event(0, 2, "k", "gpu_kernel", 100, 300, "a"),
        Event(0, 2, "k", "gpu_kernel", 310, 500, "b"),
        Event(0, 2, "map:x", "map", 600, 610),
        Event(0, 1, "c", "cpu", 400, 700),
    ]
    tl = Timeline(lanes, ev, steps=[(0, 0, 1000)], meta={"inserted": [["map:x", "map", "x", "c"]]})
    a = bs.analyse_timeline(tl, 0)
    assert a["kernels"] == [2] and a["maps"] == [1] and a["copies"] == [0]
    assert a["enqueue_kernels_ms"] == [pytest.approx(80e-6)]
    assert a["enqueue_sync_ms"] == [pytest.approx(40e-6)]
    assert a["launch_gap_ms"] == [pytest.approx(10e-6)]
    # device busy: 100-300, 310-500, 600-610 = 400 ns
    assert a["device_busy_fraction"] == [pytest.approx(0.4)]
    # control overhead 0-80, 450-600 (bookkeeping 450-550 and 590-600, dispatch 550-590)
    # outside the device's spans: 0-80 and 500-600 -> 180 ns
    assert a["sched_fraction"] == [pytest.approx(0.18)]
    # nothing computes: 0-100, 300-310, 700-1000 -> 410 ns
    assert a["nonwork_fraction"] == [pytest.approx(0.41)]
    assert a["nonwork_dispatch_kernels_ms"] == [pytest.approx(80e-6)]
    assert a["nonwork_idle_ms"] == [pytest.approx(300e-6)]


# -- the paper scene itself, a few steps --------------------------------------------------
@pytest.mark.slow
def test_paper_section_on_the_paper_scene(device):
    mode = "shared" if device.zero_copy else "copy"
    config = dataclasses.replace(
        bs.QUICK, modes=(mode,), paper_steps=4, paper_repeats=1, reference_steps=2
    )
    section, figs = bs.bench_paper(config, device)
    assert section["particles"] == [50_000, 512]
    # grid: count, 2 scan kernels, scatter, in-cell sort; collision, guard's minima,
    # integration (the double-buffered state needs no copy kernel)
    assert figs[f"paper.{mode}.launches.kernels_per_step"]["value"] == 8
    assert figs[f"paper.{mode}.reference_ms"]["value"] > 0
    assert section[mode]["critical_path_of_median_step"]
    assert section[mode]["device"] == device.name  # the device it was given


# -- asv -------------------------------------------------------------------------------------
ASV_MODULES = ["bench_paper", "bench_overhead", "bench_scaling", "bench_accuracy"]


@pytest.fixture()
def asv_modules(monkeypatch):
    monkeypatch.syspath_prepend(str(REPO))
    mods = {name: importlib.import_module(f"benchmarks.{name}") for name in ASV_MODULES}
    monkeypatch.setattr(
        mods["bench_paper"],
        "SIZES",
        {
            "scene": "pile",
            "timed_steps": 2,
            "steps": 4,
            "repeats": 1,
            "reference_steps": 2,
            "recording_blocks": 1,
            "recording_block_steps": 3,
        },
    )
    monkeypatch.setattr(
        mods["bench_overhead"],
        "SIZES",
        {"width": 4, "steps": 2, "repeats": 1, "timed_width": 4, "timed_steps": 2},
    )
    monkeypatch.setattr(
        mods["bench_scaling"],
        "SIZES",
        {
            "counts": (400, 1600),
            "ratio_count": 1600,
            "block_s": 0.01,
            "blocks": 1,
            "timed_counts": [400],
            "timed_steps": {400: 2},
        },
    )
    monkeypatch.setattr(
        mods["bench_accuracy"], "SIZES", {"gas_side": 4, "gas_steps": 10, "gas_samples": 2}
    )
    return mods


def benchmarks_of(module):
    """(class, method name) of every asv benchmark in ``module``."""
    out = []
    for cls in vars(module).values():
        if isinstance(cls, type) and cls.__module__ == module.__name__:
            for name in dir(cls):
                if name.startswith(("time_", "track_")):
                    out.append((cls, name))
    return out


def first_params(cls):
    params = getattr(cls, "params", None)
    if params is None:
        return ()
    if isinstance(params, tuple):
        return tuple(p[0] for p in params)
    return (params[0],)


@pytest.mark.slow
def test_asv_modules_import_without_asv_and_run_on_tiny_sizes(asv_modules):
    with pytest.raises(ImportError):
        importlib.import_module("asv")
    ran = []
    for mod in asv_modules.values():
        found = benchmarks_of(mod)
        assert found, mod.__name__
        caches = {}
        for cls, name in found:
            obj = cls()
            params = first_params(cls)
            if cls == asv_modules["bench_scaling"].SmallDiscStep or (
                cls == asv_modules["bench_scaling"].NumbaReferenceStep
            ):
                params = (400,)
            args = []
            if hasattr(cls, "setup_cache"):
                key = cls.setup_cache
                if key not in caches:
                    caches[key] = obj.setup_cache()
                args.append(caches[key])
            if hasattr(obj, "setup"):
                obj.setup(*args, *params)
            value = getattr(obj, name)(*args, *params)
            if name.startswith("track_"):
                assert isinstance(value, (int, float)), (cls.__name__, name)
                assert hasattr(getattr(cls, name), "unit"), (cls.__name__, name)
            ran.append(f"{cls.__name__}.{name}")
    assert "PaperFigures.track_step_per_reference" in ran
    assert "ScalingFigures.track_hetsim_exponent" in ran
    assert "BinaryImpact.track_restitution_error" in ran
    assert "SchedulerOverhead.track_per_task_us" in ran


def test_asv_conf_points_at_the_benchmarks():
    text = (REPO / "asv.conf.json").read_text()
    conf = json.loads(
        "\n".join(line for line in text.splitlines() if not line.strip().startswith("//"))
    )
    assert conf["benchmark_dir"] == "benchmarks" and conf["repo"] == "."
    assert (REPO / conf["benchmark_dir"] / "__init__.py").exists()


def test_asv_paper_benchmarks_skip_a_mode_the_commit_lacks(asv_modules):
    bench = asv_modules["bench_paper"]
    assert "mapped" in bench.MODES
    with pytest.raises(NotImplementedError, match="no memory mode 'dram'"):
        bench.PaperStep().setup("dram")
