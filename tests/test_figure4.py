import json
import os
import warnings

import pytest

from profiles import Timeline, check_nesting
from sim_tasks.app.cli import main
from sim_tasks.app.runner import default_pocl_threads
from sim_tasks.errors import DeviceError, OptionError
from sim_tasks.model.scene import load_scene
from sim_tasks.studies.figure4 import check_step, run_figure4

pytestmark = pytest.mark.timeout(600)


def test_figure4_writes_report_traces_and_summary(tmp_path):
    summary = run_figure4(load_scene("pile"), tmp_path, steps=12, cpu_workers=2, progress=False)
    assert (tmp_path / "figure4.html").stat().st_size > 1_000_000  # plotly.js inlined
    for mode in ("shared", "copy"):
        tl = Timeline.load(tmp_path / mode / "timeline.json")
        assert tl.run.mode == mode and len(tl.steps) == 12
        trace = json.loads((tmp_path / mode / "trace.json").read_text())
        assert check_nesting(trace) == []
        names = {e["args"]["name"] for e in trace["traceEvents"] if e.get("name") == "thread_name"}
        assert {"gpu-control", "cpu-worker-0", "cpu-worker-1", "opencl-queue"} <= names
        for key in ("step_ms", "phases_ms"):
            assert key in summary[mode] and key in summary["modes"][mode]
        stats = summary["modes"][mode]
        assert set(stats["utilisation"]) == set(tl.lanes)
        assert stats["critical_path"] and 0 <= stats["cpu_gpu_overlap"] <= 1
        assert stats["steps_kept"] == "0-11" and not tl.trimmed
    merged = json.loads((tmp_path / "trace.json").read_text())  # both modes, one time zero
    assert check_nesting(merged) == []
    processes = {e["args"]["name"] for e in merged["traceEvents"] if e["name"] == "process_name"}
    assert {"shared: pile / shared", "copy: pile / copy"} <= processes
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    ratio = on_disk["copy"]["step_ms"]["median"] / on_disk["shared"]["step_ms"]["median"]
    assert on_disk["copy_over_shared"] == pytest.approx(ratio)
    copies = [
        e for e in Timeline.load(tmp_path / "copy" / "timeline.json").events if e.kind == "copy"
    ]
    assert copies, "copy mode records its transfers"


def test_report_command_draws_any_timeline_against_another(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", "--scene", "pile", "--steps", "6", "--out", str(a)]) == 0
    assert main(["run", "--scene", "pile", "--steps", "6", "--mode", "copy", "--out", str(b)]) == 0
    out = tmp_path / "r.html"
    assert (
        main(
            [
                "report",
                str(a / "timeline.json"),
                "--vs",
                str(b / "timeline.json"),
                "--out",
                str(out),
                "--step",
                "3",
            ]
        )
        == 0
    )
    text = out.read_text()
    assert "pile shared" in text and "pile copy" in text
    assert "<title>pile shared vs pile copy</title>" in text  # the title names both runs
    assert "class='comparison'" in text and "ratio [95 % interval]" in text


def test_report_of_a_missing_or_bad_file_is_a_clear_error(tmp_path, capsys):
    assert main(["report", str(tmp_path / "none.json"), "--out", str(tmp_path / "x.html")]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["report", str(bad), "--out", str(tmp_path / "x.html")]) == 2
    assert "not a hetsim timeline" in capsys.readouterr().err


def test_a_step_the_runs_will_not_keep_is_refused_before_running(tmp_path, capsys):
    check_step("median", 10**6)
    check_step(5, 12)
    check_step(9_999, 10_000)
    kept = "--step 12: of 12 steps a mode, the runs keep steps 0-11$"
    with pytest.raises(OptionError, match=kept):
        check_step(12, 12)
    with pytest.raises(OptionError, match="keep steps 0-19 and 9500-9999"):
        check_step(600, 10_000)
    argv = ["figure4", "--scene", "pile", "--steps", "5", "--step", "7", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "--step 7: of 5 steps a mode" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing ran


def test_figure4_on_a_device_without_zero_copy_memory_says_what_to_run(
    tmp_path, device, monkeypatch
):
    from sim_tasks.studies import figure4

    monkeypatch.setattr(figure4, "open_device", lambda name=None: device.as_discrete())
    with pytest.raises(DeviceError, match="has no zero-copy memory: compare `hetsim run --mode"):
        figure4.run_figure4(load_scene("pile"), tmp_path, steps=4)
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_figure4_repeat_gives_the_ratio_spread_and_the_page_its_tables(tmp_path):
    summary = run_figure4(
        load_scene("pile"), tmp_path, steps=6, cpu_workers=1, progress=False, repeat=2
    )
    assert len(summary["repeats"]) == 2
    spread = summary["copy_over_shared_spread"]
    ratios = [r["ratio"] for r in summary["repeats"]]
    assert spread["min"] == min(ratios) and spread["max"] == max(ratios)
    assert spread["pooled"]["low"] <= spread["pooled"]["ratio"] <= spread["pooled"]["high"]
    assert (tmp_path / "repeat-2" / "copy" / "timeline.json").exists()
    text = (tmp_path / "figure4.html").read_text()
    assert "copy / shared over repeated runs" in text
    assert "class='comparison'" in text and "(b) copy memory against (a) shared memory" in text


def test_a_bad_step_choice_is_one_line(tmp_path, capsys):
    assert main(["figure4", "--step", "fastest", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "median, typical, p90, max" in err and "fastest" in err


@pytest.mark.timeout(300)
def test_figure4_auto_placement_draws_the_chosen_beside_the_hand_placement(tmp_path):
    summary = run_figure4(
        load_scene("pile"), tmp_path, steps=6, cpu_workers=2, progress=False, placement="auto"
    )
    record = summary["placement"]
    assert record["given"] == "auto" and record["hand"]["collide_ll"] == "cpu"
    for mode in ("shared", "copy"):
        chosen = record["chosen"][mode]
        assert set(chosen["placement"]) == set(record["hand"]) and chosen["reason"]
        assert chosen["search"]["chosen"]["placement"] == chosen["placement"]
        # each placement's run, recorded with the placement it ran
        hand_tl = Timeline.load(tmp_path / mode / "timeline.json")
        placed_tl = Timeline.load(tmp_path / f"{mode}-placed" / "timeline.json")
        assert len(placed_tl.steps) == 6 and placed_tl.run.mode == mode
        assert summary["modes"][mode]["placed"]["step_ms"]["median"] > 0
        ratio = summary["placed_over_hand"][mode]
        assert ratio["median"] == pytest.approx(ratio["repeats"][0]["ratio"])
        assert hand_tl is not placed_tl
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert (
        on_disk["placement"]["chosen"]["copy"]["placement"] == record["chosen"]["copy"]["placement"]
    )
    text = (tmp_path / "figure4.html").read_text()
    assert "(b) shared memory, chosen placement" in text and "(d) copy memory, chosen" in text
    assert "chosen against hand placement" in text
    # the copy panels compared with each other, the shared ones by the page itself
    assert "(d) copy memory, chosen placement against (c) copy memory, hand placement" in text
    assert "(b) shared memory, chosen placement against (a) shared memory, hand" in text


def test_a_bad_figure4_placement_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "p.json"
    bad.write_text("{}")
    argv = ["figure4", "--scene", "pile", "--steps", "4", "--placement", str(bad)]
    assert main([*argv, "--out", str(tmp_path / "f")]) == 2
    assert "--placement: placement file" in capsys.readouterr().err


def test_figure4_confines_pocl_before_it_opens_the_device(tmp_path, monkeypatch):
    # As in a fresh process: PoCL not yet loaded, no thread cap set. Opening the device
    # before confining it made run_scene warn that pocl_threads has no effect.
    from taskgraph import device as device_module

    if device_module._state["platforms_loaded"]:
        monkeypatch.setitem(device_module._state, "platforms_loaded", False)
    monkeypatch.delenv(device_module.POCL_THREADS_ENV, raising=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run_figure4(load_scene("pile"), tmp_path, steps=4, cpu_workers=2, progress=False)
    assert os.environ[device_module.POCL_THREADS_ENV] == str(default_pocl_threads())


def test_figure4_runs_on_the_device_it_is_given(tmp_path, device, capsys):
    """--device reaches the device figure4 opens and every run: a name no device has is
    the one-line error that names it, before anything is written; the device's own name
    runs there and the timelines say so."""
    from sim_tasks.studies import figure4

    with pytest.raises(DeviceError, match="no-such-device"):
        figure4.run_figure4(
            load_scene("pile"), tmp_path / "none", steps=3, device_name="no-such-device"
        )
    assert not (tmp_path / "none").exists()
    summary = figure4.run_figure4(
        load_scene("pile"), tmp_path / "named", steps=3, device_name=device.name, progress=False
    )
    for mode in summary["modes"]:
        assert Timeline.load(tmp_path / "named" / mode / "timeline.json").run.device == device.name
    # no small discs, but a placement may put the large-disc phases on the device
    from simscenes import large_only_scene

    large_only = large_only_scene()
    with pytest.raises(DeviceError, match="no-such-device"):
        figure4.run_figure4(
            large_only, tmp_path / "large", steps=3, placement="hand", device_name="no-such-device"
        )
