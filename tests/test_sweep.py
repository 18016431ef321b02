import json
import math

import pytest

from sim_tasks.app.cli import main
from sim_tasks.errors import InputFileError, OptionError
from sim_tasks.model.scene import SceneError, load_scene
from sim_tasks.studies.sweep import (
    ERROR_METRICS,
    choose_setting,
    elastic_gas,
    load_sweep,
    measure_cost,
    pareto_front,
    run_sweep,
    with_setting,
    write_sweep,
)

pytestmark = pytest.mark.timeout(300)


def test_pareto_front_keeps_only_undominated_points():
    pts = [(1.0, 5.0), (2.0, 3.0), (3.0, 4.0), (4.0, 1.0), (2.0, 3.0), (0.5, 9.0)]
    assert pareto_front(pts) == [5, 0, 1, 3]


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    sweep = run_sweep(
        load_scene("pile"),
        steps_per_contact=(10, 50),
        precisions=("float32",),
        sorts=(True, False),
        horizon=20,
        warmup=20,
        cost_steps=10,
        phases=2,
        log=lambda *_: None,
    )
    out = tmp_path_factory.mktemp("sweep")
    write_sweep(sweep, out)
    return sweep, out


@pytest.mark.slow
def test_sweep_measures_every_setting_and_metric(small_sweep):
    sweep, out = small_sweep
    assert len(sweep["settings"]) == 4
    for s in sweep["settings"]:
        for key in ("step_ms", "ms_per_sim_s", *ERROR_METRICS):
            assert math.isfinite(s[key]) and s[key] >= 0, key
    by_dt = {(s["steps_per_contact"], s["sort"]): s for s in sweep["settings"]}
    # a smaller step is closer to the float64 small-dt reference and drifts less
    for sort in (True, False):
        assert by_dt[50, sort]["deviation"] < by_dt[10, sort]["deviation"]
        assert by_dt[50, sort]["energy_drift"] < by_dt[10, sort]["energy_drift"]
    written = json.loads((out / "sweep.json").read_text())
    assert written["scene"] == "pile"
    # the probes: every pair, place and speed of the pile, at each time step measured
    assert {(p["steps_per_contact"], p["precision"]) for p in written["probes"]} == {
        (10, "float32"),
        (50, "float32"),
    }
    for p in written["probes"]:
        assert len(p["impacts"]) == 2 * 3 * 2  # pairs x places x (settling, slowest bounce)
        worst = max(max(-i["restitution"]["min"], i["restitution"]["max"]) for i in p["impacts"])
        setting = next(
            s for s in sweep["settings"] if s["steps_per_contact"] == p["steps_per_contact"]
        )
        assert setting["restitution_error"] == worst
        assert setting["resting_error"] == abs(p["resting"]["error"])
    html = (out / "speed_vs_error.html").read_text()
    assert "Pareto front" in html and "energy_drift" in html
    for metric, front in sweep["pareto"].items():
        assert front, metric


@pytest.mark.slow
def test_choose_setting_picks_the_cheapest_that_meets_every_target(small_sweep):
    sweep, _ = small_sweep
    loose = choose_setting(sweep, {"energy_drift": 1.0})
    assert loose["ms_per_sim_s"] == min(s["ms_per_sim_s"] for s in sweep["settings"])
    tight = min(s["energy_drift"] for s in sweep["settings"])
    chosen = choose_setting(sweep, {"energy_drift": tight})
    assert chosen["energy_drift"] == tight
    with pytest.raises(
        SceneError,
        match=r"no measured setting meets .* energy_drift <= 1e-12 "
        r"\(best measured",
    ):
        choose_setting(sweep, {"energy_drift": 1e-12})


@pytest.mark.slow
def test_run_with_an_accuracy_target_says_which_setting_it_chose(small_sweep, tmp_path, capsys):
    _, out = small_sweep
    scene = tmp_path / "pile.toml"
    text = open(load_scene("pile").source).read()
    scene.write_text(text + f'\n[accuracy]\ndeviation = 1.0\nsweep = "{out / "sweep.json"}"\n')
    assert main(["run", "--scene", str(scene), "--steps", "5", "--out", str(tmp_path / "r")]) == 0
    said = capsys.readouterr().out
    assert "accuracy targets met by the cheapest measured setting: t_c/" in said
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["precision"] == "float32"


def test_accuracy_target_without_a_sweep_is_a_clear_error(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(open(load_scene("pile").source).read() + "\n[accuracy]\nmax_overlap = 0.1\n")
    assert main(["run", "--scene", str(scene), "--steps", "2", "--out", str(tmp_path)]) == 2
    assert "names no sweep" in capsys.readouterr().err


@pytest.mark.slow
def test_sweep_command(tmp_path, capsys):
    assert (
        main(
            [
                "sweep",
                "--scene",
                "binary",
                "--steps-per-contact",
                "20",
                "--precisions",
                "float32",
                "--sort",
                "off",
                "--warmup",
                "0",
                "--horizon",
                "10",
                "--cost-steps",
                "5",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    said = capsys.readouterr().out
    assert "Pareto front, restitution_error against cost" in said
    assert "Impact probes (errors over 8 contact phases" in said
    assert (tmp_path / "sweep.json").exists()


def test_sweep_command_refuses_a_bad_option(tmp_path, capsys):
    assert main(["sweep", "--sort", "sideways", "--out", str(tmp_path)]) == 2
    assert "sideways" in capsys.readouterr().err


def test_the_elastic_gas_takes_the_scene_box_material_and_settling_speed():
    pile = load_scene("pile")
    gas = elastic_gas(pile, "float64")
    assert gas.box_size == pile.box_size and gas.box_origin == pile.box_origin
    assert gas.material.stiffness == pile.material.stiffness
    assert gas.material.restitution == 1.0 and gas.gravity == (0.0, 0.0)
    assert gas.n_small == 16 * 16
    # at the far corner, three radii off the walls
    assert gas.small_pos.max() <= 0.04 - 3e-3 + 1e-4
    assert gas.small_pos.min() >= 3e-3 - 1e-4
    rms = math.sqrt((gas.small_vel**2).sum(axis=1).mean())
    assert rms == pytest.approx(math.sqrt(9.81 * 1e-3), rel=0.15)
    assert elastic_gas(load_scene("binary"), "float32").n_small == 4  # what fits 2 x 1 cm


def _setting(n, cost, **errors):
    base = {m: 0.01 for m in ERROR_METRICS}
    return {
        "steps_per_contact": n,
        "precision": "float32",
        "sort": False,
        "mode": "shared",
        "cpu_workers": 1,
        "step_ms": cost,
        "ms_per_sim_s": cost * 1e3,
        **base,
        **errors,
    }


def test_a_missed_probe_contact_is_an_unbounded_error_on_file_and_in_the_choice(tmp_path):
    """A setting that missed a contact has an infinite restitution error: written as
    null, read back as infinite, never on a front, never chosen for a target."""
    sweep = {
        "scene": "s",
        "settings": [
            _setting(10, 1.0, restitution_error=math.inf),
            _setting(50, 5.0, restitution_error=0.015),
        ],
        "probes": [],
        "pareto": {"restitution_error": pareto_front([(1e3, math.inf), (5e3, 0.015)])},
    }
    assert sweep["pareto"]["restitution_error"] == [1]
    write_sweep(sweep, tmp_path)
    text = (tmp_path / "sweep.json").read_text()
    assert '"restitution_error": null' in text and "Infinity" not in text
    loaded = load_sweep(tmp_path / "sweep.json")
    assert loaded["settings"][0]["restitution_error"] == math.inf
    assert choose_setting(loaded, {"restitution_error": 1.0})["steps_per_contact"] == 50
    loaded["settings"][1]["restitution_error"] = math.inf
    with pytest.raises(SceneError, match="restitution_error <= 1 \\(every setting missed a probe"):
        choose_setting(loaded, {"restitution_error": 1.0})


def test_a_target_an_older_sweep_did_not_measure_is_a_clear_error():
    old = {"scene": "s", "settings": [_setting(10, 1.0)]}
    del old["settings"][0]["resting_error"]
    with pytest.raises(
        InputFileError, match=r"does not measure \['resting_error'\] \(an older sweep\)"
    ):
        choose_setting(old, {"resting_error": 0.01})


def test_a_cost_is_measured_in_blocks_of_the_steps_asked_for(device):
    scene = with_setting(load_scene("pile"), 20, "float32", True)
    cost = measure_cost(scene, "shared", 1, 7, 3, device=device)
    assert len(cost["step_ms_blocks"]) == 3
    assert cost["step_ms_p10"] <= cost["step_ms"] <= cost["step_ms_p90"]
    assert cost["ms_per_sim_s"] > 0
    with pytest.raises(ValueError, match="cost blocks must be 1 to steps"):
        measure_cost(scene, "shared", 1, 2, 3, device=device)


def test_more_cost_blocks_than_cost_steps_is_refused_before_any_run():
    with pytest.raises(OptionError, match="--cost-blocks must be 1 to --cost-steps"):
        run_sweep(load_scene("pile"), cost_steps=2, cost_blocks=3, log=lambda *_: None)
