import math

import pytest
from test_report import javascript_errors, render

from sim_tasks.studies.sweep import ERROR_METRICS, pareto_front
from sim_tasks.studies.sweeppage import cost_range, knee, pick, write_sweep_page

pytestmark = pytest.mark.timeout(120)


def hand_sweep() -> dict:
    """Four settings of a made-up scene: errors fall as the step shrinks, cost rises;
    ``resting_error`` is exactly 0 everywhere (no gravity) and ``deviation`` 0 at n=80."""
    settings = []
    for n, step_ms in ((10, 1.0), (20, 1.6), (40, 3.3), (80, 6.4)):
        dt = 1e-3 / n
        errors = {m: 0.5 / n ** (1 + k / 4) for k, m in enumerate(ERROR_METRICS)}
        errors["resting_error"] = 0.0
        errors["deviation"] = 0.0 if n == 80 else 4.0 / n
        settings.append(
            {
                "steps_per_contact": n,
                "dt_s": dt,
                "precision": "float32",
                "sort": n % 20 == 0,
                "mode": "shared",
                "cpu_workers": 1,
                "step_ms": step_ms,
                "step_ms_p10": 0.9 * step_ms,
                "step_ms_p90": 1.3 * step_ms,
                "ms_per_sim_s": step_ms / dt,
                **errors,
            }
        )
    fronts = {m: pareto_front([(s["ms_per_sim_s"], s[m]) for s in settings]) for m in ERROR_METRICS}
    return {"scene": "made-up", "cost_steps": 30, "settings": settings, "pareto": fronts}


def test_cost_spread_is_p10_to_p90_or_the_range_of_blocks():
    s = hand_sweep()["settings"][0]
    low, high = cost_range(s)
    assert low == pytest.approx(0.9 * s["ms_per_sim_s"] / 1000)
    assert high == pytest.approx(1.3 * s["ms_per_sim_s"] / 1000)
    blocks = {**s, "step_ms_blocks": [0.8, 1.0, 1.5]}
    assert cost_range(blocks) == pytest.approx((0.8 * 10.0, 1.5 * 10.0))  # 10 s/ms here


def test_the_box_names_the_cheapest_setting_meeting_the_targets_or_each_knee():
    sweep = hand_sweep()
    text, picked = pick(sweep, {"max_overlap": 0.5 / 20 + 1e-9})
    assert [p["steps_per_contact"] for p in picked] == [20] and "t_c/20" in text
    text, picked = pick(sweep, {"max_overlap": 1e-9})
    assert picked == [] and "No setting meets" in text
    text, picked = pick(sweep, None)
    assert "knee" in text and len(picked) == len(ERROR_METRICS)
    # errors falling as a power of the cost have no knee past the first bend: a middle point
    assert knee(sweep, "energy_drift")["steps_per_contact"] in (20, 40)


@pytest.mark.slow
def test_sweep_page_renders_with_box_error_bars_labels_and_table(tmp_path):
    sweep = hand_sweep()
    path = write_sweep_page(sweep, tmp_path / "speed_vs_error.html", {"max_overlap": 0.03})
    dom, console = render(path, tmp_path)
    assert javascript_errors(console) == []
    assert dom.count('class="main-svg"') >= 1, "plotly drew nothing"
    assert 'id="pick"' in dom and "Pick t_c/20" in dom
    assert dom.count('class="errorbar"') >= len(sweep["settings"])
    assert "t_c/40 f32 sort" in dom  # points are labelled
    assert '<table id="settings">' in dom and dom.count('class="picked"') == 1
    for unit in ("overlap / small radius", "small radii", "s of run per simulated s"):
        assert unit in dom
    assert "e-18" not in dom and "1e-18" not in path.read_text()
    assert not any(math.isnan(s["ms_per_sim_s"]) for s in sweep["settings"])
