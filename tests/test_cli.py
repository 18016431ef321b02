import json

import pytest

from profiles import Timeline
from sim_tasks.cli import main

pytestmark = pytest.mark.timeout(300)


def tl_memory(out):
    return Timeline.load(out / "timeline.json").meta["memory"]


def test_run_writes_summary_and_timeline(tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        main(["run", "--scene", "pile", "--steps", "20", "--cpu-workers", "2", "--out", str(out)])
        == 0
    )
    text = capsys.readouterr().out
    assert "step  median" in text and "build_grid" in text
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "scene",
        "mode",
        "steps",
        "cpu_workers",
        "device",
        "particles",
        "step_ms",
        "phases_ms",
    ):
        assert key in summary
    assert summary["particles"] == {"small": 120, "large": 4}
    assert summary["mode"] == "shared" and summary["memory"] == tl_memory(out)
    assert f"mode shared ({summary['memory']} memory)" in text
    assert set(summary["step_ms"]) == {"median", "p10", "p90"}
    assert summary["steps"] == 20 and summary["steps_measured"] == 19
    tl = Timeline.load(out / "timeline.json")
    assert len(tl.steps) == 20 and tl.meta["scene"] == "pile"


def test_paper_scene_runs_from_the_command_line(tmp_path, capsys):
    assert main(["run", "--scene", "paper", "--steps", "3", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "summary.json").read_text())["particles"]["small"] == 50000


def test_bad_scene_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[box]\nwidth = -1\nheight = 1\n")
    assert main(["run", "--scene", str(bad), "--steps", "2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "box.width must be a positive number, got -1" in err
    assert "Traceback" not in err


def test_bad_arguments_exit_with_usage(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--steps", "0"])
    assert "expected a positive integer, got 0" in capsys.readouterr().err


def test_graph_command_writes_mermaid_and_dot(tmp_path):
    dot = tmp_path / "g.dot"
    assert (
        main(
            ["graph", "--scene", "pile", "--cpu-workers", "2", "--format", "dot", "--out", str(dot)]
        )
        == 0
    )
    text = dot.read_text()
    assert text.startswith('digraph "step:pile"') and "build_grid -> collide_ss;" in text
