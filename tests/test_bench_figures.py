"""Figures and their gates (``sim_tasks.bench.figures``)."""

import math

from sim_tasks.bench.figures import figure, gate_verdict


def test_gate_verdicts():
    def fig(value, **gate):
        return figure(value, "1", "ratio", **gate)

    assert gate_verdict(fig(1.0), fig(1.2, factor=1.35))[0] == "ok"
    assert gate_verdict(fig(1.0), fig(1.5, factor=1.35)) == ("REGRESSED", "x1.5")
    assert gate_verdict(fig(1.0), fig(0.5, factor=1.35))[0] == "improved"
    # factor and floor: both must be exceeded
    assert gate_verdict(fig(0.01), fig(0.03, factor=1.5, abs_tol=0.05))[0] == "ok"
    acc = figure(-0.010, "1", "accuracy", better="zero", abs_tol=1e-3)
    worse = figure(-0.012, "1", "accuracy", better="zero", abs_tol=1e-3)
    better = figure(0.001, "1", "accuracy", better="zero", abs_tol=1e-3)
    assert gate_verdict(acc, worse)[0] == "REGRESSED"
    assert gate_verdict(acc, better)[0] == "improved"
    # a prediction over a measurement: an error factor max(r, 1/r) grown by the factor
    one = figure(1.05, "1", "ratio", better="one", factor=1.2)
    assert gate_verdict(one, figure(1.2, "1", "ratio", better="one", factor=1.2))[0] == "ok"
    assert gate_verdict(one, figure(1.3, "1", "ratio", better="one", factor=1.2))[0] == (
        "REGRESSED"
    )
    assert gate_verdict(one, figure(0.75, "1", "ratio", better="one", factor=1.2))[0] == (
        "REGRESSED"  # 1 / 0.75 = 1.33, x1.27 of 1.05: under-predicting counts alike
    )
    assert gate_verdict(figure(0.7, "1", "ratio", better="one", factor=1.2), one)[0] == ("improved")
    count = figure(12, "count", "count", abs_tol=0)
    assert gate_verdict(count, figure(13, "count", "count", abs_tol=0))[0] == "REGRESSED"
    assert gate_verdict(fig(1.0), figure(5.0, "1", "info"))[0] == "info"
    assert figure(math.nan, "ms", "time")["value"] is None
