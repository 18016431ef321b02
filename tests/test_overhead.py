"""The overhead measurement runs every case, recorded and not (its figures are not
asserted beyond being positive times); ``hetsim bench --only overhead`` reports them."""

import pytest

from profiles import overhead

pytestmark = pytest.mark.timeout(120)

CASES = ("cpu-wide", "cpu-chain", "gpu-chain", "ping-pong")


def test_measure_times_every_case_recorded_and_not(device):
    figures = overhead.measure(width=10, steps=2, repeats=1, workers=1)
    assert set(figures) == {f"{c}/{r}" for c in CASES for r in ("recorded", "unrecorded")} | {
        "device"
    }
    assert all(v > 0 for k, v in figures.items() if "/" in k)
    assert figures["device"] == device.name
