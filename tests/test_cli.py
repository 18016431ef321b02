import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from profiles import Timeline
from sim_tasks.app.cli import main

pytestmark = pytest.mark.timeout(300)


def tl_memory(out):
    return Timeline.load(out / "timeline.json").run.memory


def test_run_writes_summary_and_timeline(tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        main(["run", "--scene", "pile", "--steps", "20", "--cpu-workers", "2", "--out", str(out)])
        == 0
    )
    text = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    # the table lists the costliest phases (which ones depends on the machine's timing)
    assert (
        "step  median" in text and max(summary["phases_ms"], key=summary["phases_ms"].get) in text
    )
    assert "build_grid" in summary["phases_ms"]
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
    assert len(tl.steps) == 20 and tl.run.scene == "pile"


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


# -- output folders ---------------------------------------------------------------------


def run_pile(out, *extra):
    return main(
        ["run", "--scene", "pile", "--steps", "5", "--no-progress", "--out", str(out), *extra]
    )


def test_an_earlier_run_in_out_is_refused_before_any_compute(tmp_path, capsys, monkeypatch):
    assert run_pile(tmp_path) == 0
    capsys.readouterr()

    def no_compute(*args, **kwargs):
        raise AssertionError("the folder must be checked before the scene is loaded")

    monkeypatch.setattr("sim_tasks.app.commands.load_scene", no_compute)
    assert run_pile(tmp_path) == 2
    err = capsys.readouterr().err
    assert "holds an earlier run (summary.json, timeline.json, state.npz)" in err
    assert "Traceback" not in err


def test_force_replaces_an_earlier_run(tmp_path, capsys):
    assert main(["run", "--scene", "binary", "--steps", "4", "--out", str(tmp_path)]) == 0
    (tmp_path / "checkpoint.npz").write_bytes(b"stale")
    assert run_pile(tmp_path, "--force") == 0
    assert json.loads((tmp_path / "summary.json").read_text())["scene"] == "pile"
    assert not (tmp_path / "checkpoint.npz").exists()  # nothing of the other scene is left


def test_a_file_as_out_is_refused_at_once(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("x")
    assert run_pile(target) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_the_run_names_the_files_it_wrote(tmp_path, capsys):
    assert run_pile(tmp_path) == 0
    out = capsys.readouterr().out
    assert f"wrote summary.json, timeline.json, state.npz (5 steps) in {tmp_path}" in out


# -- report -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("recorded")
    assert run_pile(out) == 0
    return out / "timeline.json"


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"[1, 2, 3]", "is not a hetsim timeline"),
        (b'{"lanes": []}', "is not a hetsim timeline"),
        (b"\x89PNG\r\n\x1a\n\x00\x00", "is not a hetsim timeline"),
        (b"{not json", "not valid JSON"),
    ],
)
def test_report_refuses_what_is_not_a_timeline(tmp_path, capsys, content, expected):
    bad = tmp_path / "t.json"
    bad.write_bytes(content)
    assert main(["report", str(bad), "--out", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_report_bad_arguments_are_one_line_each(tmp_path, capsys, recorded):
    cases = [
        (["report", str(tmp_path), "--out", str(tmp_path / "r.html")], "is a folder"),
        (["report", str(recorded), "--out", str(tmp_path)], "--out"),
        (["report", str(recorded), "--out", "r.html", "--step", "99"], "--step 99: "),
        (["report", str(recorded), "--out", "r.html", "--extent-ms", "-1"], "--extent-ms"),
        (["report", str(recorded), "--out", "r.html", "--step", "x"], "--step must be"),
    ]
    for argv, expected in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert expected in err and "Traceback" not in err, (argv, err)
        assert len(err) < 300, err
    assert main(["report", str(recorded), "--out", "r.html", "--step", "99"]) == 2
    assert "keeps steps 0-4" in capsys.readouterr().err
    assert not (tmp_path / "r.html").exists()


def test_report_writes_its_file_atomically(tmp_path, capsys, recorded):
    out = tmp_path / "r.html"
    assert main(["report", str(recorded), "--out", str(out), "--step", "3"]) == 0
    assert out.read_text().startswith("<html") or "<html" in out.read_text()[:200]
    assert [p.name for p in tmp_path.iterdir()] == ["r.html"]


def test_figure4_bad_arguments_are_refused_before_running(tmp_path, capsys):
    base = ["figure4", "--scene", "pile", "--steps", "5", "--out", str(tmp_path)]
    assert main([*base, "--extent-ms", "0"]) == 2
    assert "--extent-ms must be a positive number" in capsys.readouterr().err
    assert main([*base, "--step", "5"]) == 2
    assert "--step 5: of 5 steps a mode, the runs keep steps 0-4" in capsys.readouterr().err


# -- interrupts -----------------------------------------------------------------------------


def start_long_run(out):
    """``hetsim run`` of the pile scene for far longer than any test, in a subprocess;
    returns once it has written its first checkpoint (it is then stepping)."""
    env = {**os.environ, "POCL_MAX_PTHREAD_COUNT": "1", "PYTHONUNBUFFERED": "1"}
    argv = ["run", "--scene", "pile", "--steps", "10000000", "--checkpoint-every", "25"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_tasks.app.cli", *argv, "--no-progress", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    deadline = time.monotonic() + 150
    while not (out / "checkpoint.npz").exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"the run did not start stepping: {proc.communicate()}")
        time.sleep(0.05)
    return proc


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_at_a_step_and_writes_everything(tmp_path, sig, status):
    out = tmp_path / "run"
    proc = start_long_run(out)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == status, stderr
    assert "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    reached = summary["step_reached"]
    assert summary["stopped"] == "interrupted" and summary["signal"] == sig.name
    assert summary["steps"] == reached > 0
    with np.load(out / "state.npz") as z:
        assert int(z["step"]) == reached
    assert len(Timeline.load(out / "timeline.json").steps) == reached
    last = stderr.strip().splitlines()[-1]
    assert f"{sig.name} after {reached} steps" in last
    assert f"--resume {out / 'state.npz'} --out {out}" in last
    assert "step  median" in stdout  # the summary table, as after a finished run
    # ... and the run goes on from there, into the same folder
    assert main(["run", "--scene", "pile", "--steps", "3", "--no-progress",
                 "--resume", str(out / "state.npz"), "--out", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "summary.json").read_text())["step_reached"] == reached + 3


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_second_signal_while_writing_corrupts_nothing(tmp_path):
    out = tmp_path / "run"
    proc = start_long_run(out)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    summary = json.loads((out / "summary.json").read_text())
    Timeline.load(out / "timeline.json")
    with np.load(out / "state.npz") as z:
        assert int(z["step"]) == summary["step_reached"]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporaries left


# -- CPU workers ------------------------------------------------------------------------------


def test_more_workers_than_cores_is_one_warning_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("taskgraph.threaded.available_cores", lambda: 2)
    assert run_pile(tmp_path, "--cpu-workers", "5") == 0
    err = capsys.readouterr().err
    assert "hetsim: warning: 5 CPU workers on 2 cores: they will share cores" in err
    assert "warnings.warn" not in err


@pytest.mark.timeout(60)
def test_workers_the_system_refuses_are_one_error_and_leave_no_thread(
    tmp_path, capsys, monkeypatch
):
    import threading

    started = []
    real_start = threading.Thread.start

    def start(self):
        if self.name.startswith("cpu-worker") and len(started) >= 3:
            raise RuntimeError("can't start new thread")
        started.append(self.name)
        real_start(self)

    monkeypatch.setattr(threading.Thread, "start", start)
    before = set(threading.enumerate())
    assert run_pile(tmp_path, "--cpu-workers", "1000") == 2
    err = capsys.readouterr().err
    assert "started 3 of 1000 CPU worker threads" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) <= 2  # the oversubscription warning, the error
    assert set(threading.enumerate()) <= before
    assert not list(tmp_path.iterdir())  # nothing ran, so nothing is left to mix with


# -- scenes that cannot be read or cannot fit -------------------------------------------------


def test_scene_files_that_cannot_be_read_are_one_line(tmp_path, capsys):
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'# caf\xe9\nname = "x"\n')
    garbage = tmp_path / "garbage.toml"
    garbage.write_bytes(bytes(range(256)) * 4)
    for scene, expected in [
        (latin, "not UTF-8"),
        (garbage, "not UTF-8"),
        (tmp_path, "is a directory, not a scene file"),
    ]:
        assert run_pile_scene(tmp_path / "out", scene) == 2
        err = capsys.readouterr().err
        assert expected in err and "Traceback" not in err and len(err.splitlines()) == 1, err


def run_pile_scene(out, scene, *extra):
    argv = ["run", "--scene", str(scene), "--steps", "2", "--no-progress", "--out", str(out)]
    return main([*argv, *extra])


def test_a_scene_too_big_for_memory_is_refused_by_field(tmp_path, capsys):
    big = tmp_path / "big.toml"
    big.write_text(
        "[box]\nwidth = 1.0\nheight = 1.0\n"
        "[material]\nstiffness = 1000.0\nrestitution = 0.5\ndensity = 1.0\n"
        "[small]\nradius = 1e-5\ncount = 100\n"
    )
    assert run_pile_scene(tmp_path / "out", big) == 2  # int32 cell indices cannot hold it
    err = capsys.readouterr().err
    assert "gives more than 2^28 cells" in err and len(err.splitlines()) == 1, err
    big.write_text(big.read_text().replace("1e-5", "1e-4"))  # 2.5e7 cells: over 100 MiB
    assert run_pile_scene(tmp_path / "out", big, "--max-memory", "100M") == 2
    err = capsys.readouterr().err
    assert "box" in err and "MiB" in err and len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    assert run_pile_scene(tmp_path / "out", "pile", "--max-memory", "1K") == 2
    assert "needs" in capsys.readouterr().err
    assert run_pile_scene(tmp_path / "out", "pile", "--max-memory", "lots") == 2
    assert "--max-memory must be bytes or a size like 2G" in capsys.readouterr().err


def test_a_long_run_keeps_a_window_and_streams_every_span(tmp_path, capsys):
    argv = ["--keep-first", "2", "--keep-last", "3", "--stream"]
    assert main(["run", "--scene", "pile", "--steps", "12", "--no-progress",
                 "--out", str(tmp_path), *argv]) == 0  # fmt: skip
    tl = Timeline.load(tmp_path / "timeline.json")
    assert [s for s, _, _ in tl.steps] == [0, 1, 9, 10, 11]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["steps_kept"] == "0-1, 9-11" and summary["steps_measured"] == 11
    streamed = Timeline.load(tmp_path / "events.jsonl")
    assert sorted({e.step for e in streamed.events}) == list(range(12))
    assert "events.jsonl" in capsys.readouterr().out
    assert run_pile(tmp_path / "b", "--keep-first", "0") == 2
    assert "--keep-first must keep the 1 warm-up step(s), got 0" in capsys.readouterr().err


def test_devices_lists_each_device_with_its_memory_facts(capsys):
    assert main(["devices"]) == 0
    text = capsys.readouterr().out
    assert "host-unified memory:" in text and "default mode" in text and text.startswith("*")
    assert main(["devices", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed[0]["rank"] == 0 and {"zero_copy", "svm", "fp64"} <= set(listed[0])


def test_device_option_reaches_every_command_and_a_wrong_one_is_one_line(tmp_path, capsys):
    from taskgraph.device import DEVICE_ENV

    before = os.environ.get(DEVICE_ENV)
    # graph asks a device only for --mode shared (its zero-copy mechanism)
    code = main(["graph", "--scene", "pile", "--mode", "shared", "--device", "no-such-gpu"])
    err = capsys.readouterr().err
    assert code == 2 and "no OpenCL device matches HETSIM_DEVICE 'no-such-gpu'" in err
    assert len(err.strip().splitlines()) == 1
    assert os.environ.get(DEVICE_ENV) == before  # restored
    for command in ("figure4", "sweep", "bench"):
        with pytest.raises(SystemExit):
            main([command, "--device", "x", "--help"])
        assert "--device" in capsys.readouterr().out


def test_run_says_which_memory_mode_and_why(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--scene", "pile", "--steps", "3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode_reason"].startswith("default: ") and summary["mode_reason"] in text
    assert summary["mode"] == ("shared" if summary["zero_copy"] else "copy")


@pytest.mark.timeout(120)
def test_a_reader_that_goes_away_is_no_traceback(tmp_path):
    """`hetsim run ... | head -1`: the run's results are written, and no traceback."""
    env = {**os.environ, "POCL_MAX_PTHREAD_COUNT": "1"}
    argv = ["run", "--scene", "binary", "--steps", "3", "--no-progress", "--out", str(tmp_path)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_tasks.app.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    proc.stdout.close()  # the reader is gone before anything is written
    stderr = proc.stderr.read().decode()
    assert proc.wait(timeout=100) == 1
    assert "Traceback" not in stderr and "BrokenPipeError" not in stderr, stderr
    assert (tmp_path / "state.npz").exists()


@pytest.mark.parametrize("workers", [None, 2])
def test_run_placement_auto_is_calibrated_with_the_runs_workers_and_device(
    monkeypatch, tmp_path, workers
):
    import sim_tasks.studies.placement as placement
    from taskgraph import default_cpu_workers

    seen = {}
    real = placement.resolve_placement

    def resolve(value, scene, mode, cpu_workers, phases="all", device=None):
        seen.update(workers=cpu_workers, device=device)
        return real(value, scene, mode, cpu_workers, phases=phases, device=device)

    monkeypatch.setattr(placement, "resolve_placement", resolve)
    args = ["run", "--scene", "pile", "--steps", "3", "--placement", "auto", "--no-progress"]
    if workers:
        args += ["--cpu-workers", str(workers)]
    assert main([*args, "--out", str(tmp_path / "run")]) == 0
    assert seen["workers"] == (workers or default_cpu_workers())
    assert seen["device"] is not None
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["cpu_workers"] == seen["workers"]
