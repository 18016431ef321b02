"""The examples run as tests."""

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from profiles import Timeline
from taskgraph import SerialExecutor

pytestmark = pytest.mark.timeout(120)
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def load(name):
    """Import an example as an ordinary module (numba's cache needs an importable one)."""
    if str(EXAMPLES) not in sys.path:
        sys.path.insert(0, str(EXAMPLES))
    return importlib.import_module(name)


def test_custom_graph_example_runs_and_writes_its_timeline(tmp_path, device):
    example = load("custom_graph")
    data, timeline, path = example.main(tmp_path, steps=4, n=4096)
    assert Timeline.load(path) == timeline
    assert {timeline.lanes[e.lane] for e in timeline.events if e.kind == "cpu"} <= {
        "cpu-worker-0",
        "cpu-worker-1",
    }
    assert sum(e.kind == "gpu_kernel" for e in timeline.events) == 4 * 2
    u = data["u"].astype(np.float64)
    assert np.sqrt((u**2).sum()) == pytest.approx(1.0, rel=1e-5)
    assert data["counts"].sum() == 4096


def test_custom_graph_serial_equals_threaded(tmp_path, device):
    example = load("custom_graph")
    threaded, _, _ = example.main(tmp_path / "t", steps=3, n=4096)
    serial, _, _ = example.main(tmp_path / "s", steps=3, n=4096, executor=SerialExecutor)
    for name in threaded:
        assert threaded[name].tobytes() == serial[name].tobytes(), name


@pytest.mark.slow
def test_placement_example_finds_its_known_best_placement(device):
    example = load("placement_graph")
    choice, measured = example.place(device, n=1 << 15)
    # Each any task was measured on both sides, and the 10x-cheaper side is chosen.
    for task in ("relax", "moments"):
        assert measured.cost(task, "cpu") is not None and measured.cost(task, "gpu") is not None
    assert choice.chosen.placement == example.KNOWN_BEST
    assert {c.origin for c in choice.candidates} >= {"start", "all cpu"}


def test_placement_example_sides_agree(device):
    example = load("placement_graph")
    graph = example.build_graph(device, 4096)
    out = {}
    for label, placement in (("best", example.KNOWN_BEST), ("flip", example.KNOWN_BEST.flipped())):
        data = example.initial_data(4096)
        from taskgraph import policy_for

        data.attach(policy_for("mapped", device))
        SerialExecutor(device).run(placement.apply(graph), data, 2)
        out[label] = data.snapshot()
    # float32 sweeps in the same order; the moments in float64 over the same values
    np.testing.assert_allclose(out["best"]["u"], out["flip"]["u"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(out["best"]["moments"], out["flip"]["moments"], rtol=1e-6)
