import json

import pytest

from sim_tasks.cli import main
from sim_tasks.scene import SceneError, load_scene
from sim_tasks.sweep import choose_setting, pareto_front, run_sweep, write_sweep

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
        for key in (
            "step_ms",
            "ms_per_sim_s",
            "restitution_error",
            "energy_drift",
            "max_overlap",
            "deviation",
        ):
            assert s[key] >= 0, key
    by_dt = {(s["steps_per_contact"], s["sort"]): s for s in sweep["settings"]}
    # a smaller step is closer to the float64 small-dt reference and drifts less
    for sort in (True, False):
        assert by_dt[50, sort]["deviation"] < by_dt[10, sort]["deviation"]
        assert by_dt[50, sort]["energy_drift"] < by_dt[10, sort]["energy_drift"]
    assert json.loads((out / "sweep.json").read_text())["scene"] == "pile"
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
    assert "Pareto front, restitution_error against cost" in capsys.readouterr().out
    assert (tmp_path / "sweep.json").exists()
    assert main(["sweep", "--sort", "sideways", "--out", str(tmp_path)]) == 2
