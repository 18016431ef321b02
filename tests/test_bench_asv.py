"""The asv benchmark modules (``benchmarks/``): they import without asv, call the suite's
code (``sim_tasks.bench``) and run on tiny sizes."""

import importlib
import json
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(300)

REPO = Path(__file__).resolve().parents[1]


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
