"""``hetsim batch`` (sim_tasks.studies.batch): one folder per scene, a failing scene
reported while the others complete, ``--resume`` skipping finished runs, and a worker
killed mid-batch losing nothing, on a local Dask cluster of 2 worker processes."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from sim_tasks.app.cli import main
from sim_tasks.errors import OptionError, OutputError
from sim_tasks.studies.batch import batch_scenes, run_batch
from sim_tasks.studies.cluster import open_pool

PILE = Path(__file__).parents[1] / "sim_tasks" / "model" / "scenes" / "pile.toml"


def write_scenes(folder: Path, count: int, bad: bool = False) -> Path:
    """``count`` variants of the 124-disc pile scene (other seeds), and one whose
    stiffness is negative when ``bad``."""
    folder.mkdir(parents=True, exist_ok=True)
    text = PILE.read_text()
    for i in range(count):
        (folder / f"pile{i}.toml").write_text(
            text.replace('name = "pile"', f'name = "pile{i}"').replace("seed = 3", f"seed = {i}")
        )
    if bad:
        (folder / "bad.toml").write_text(text.replace("stiffness = 50.0", "stiffness = -5.0"))
    return folder


@pytest.fixture(scope="module")
def cluster():
    pytest.importorskip("distributed")
    with open_pool(workers=2) as pool:
        yield pool


def test_batch_scenes_names_each_once(tmp_path):
    folder = write_scenes(tmp_path / "s", 2)
    names = batch_scenes([str(folder), "pile", str(folder / "pile0.toml")])
    assert [n for n, _ in names] == ["pile0", "pile1", "pile", "pile0-2"]
    with pytest.raises(OptionError, match="holds no"):
        batch_scenes([str(tmp_path)])


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_bad_scene_is_reported_and_the_others_complete(tmp_path, cluster, capsys):
    scenes = write_scenes(tmp_path / "s", 2, bad=True)
    out = tmp_path / "out"
    code = main(
        ["batch", str(scenes), "--steps", "5", "--out", str(out), "--cluster", cluster.address]
    )
    assert code == 1
    batch = json.loads((out / "batch.json").read_text())
    runs = {r["name"]: r for r in batch["runs"]}
    assert sorted(runs) == ["bad", "pile0", "pile1"] and batch["failed"] == 1
    assert runs["bad"]["error"].startswith("SceneError: ") and "stiffness" in runs["bad"]["error"]
    for name in ("pile0", "pile1"):
        assert runs[name]["ok"] and (out / name / "state.npz").is_file()
        assert runs[name]["result"]["steps"] == 5
        assert runs[name]["machine"]["runs_sharing_cores"] == 2
    page = (out / "batch.html").read_text()
    assert "stiffness" in page and "pile1" in page
    assert "FAILED" in capsys.readouterr().out
    with pytest.raises(OutputError, match="--resume"):
        run_batch([str(scenes)], 5, out, cluster=cluster.address, log=lambda *_: None)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_resume_skips_finished_runs(tmp_path, cluster):
    scenes = write_scenes(tmp_path / "s", 3)
    out = tmp_path / "out"
    run_batch([str(scenes)], 5, out, cluster=cluster.address, log=lambda *_: None)
    kept = {n: (out / n / "run.json").stat().st_mtime_ns for n in ("pile0", "pile2")}
    (out / "pile1" / "run.json").unlink()  # as if the client stopped before pile1 finished
    lines: list[str] = []
    batch = run_batch([str(scenes)], 5, out, cluster=cluster.address, resume=True, log=lines.append)
    assert "resume: 2 of 3 runs already finished, skipped" in lines
    assert "batch: 1 runs" in lines[1]
    assert [r["name"] for r in batch["runs"]] == ["pile0", "pile1", "pile2"]
    assert all(r["ok"] for r in batch["runs"])
    assert {n: (out / n / "run.json").stat().st_mtime_ns for n in kept} == kept


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_killed_worker_loses_nothing(tmp_path, cluster):
    """SIGKILL one worker process while it runs a scene: Dask runs it again on the other
    (or the restarted) worker; every scene ends with exactly one successful record."""
    scenes = write_scenes(tmp_path / "s", 4)
    out = tmp_path / "out"
    result: dict = {}

    def batch() -> None:
        result["batch"] = run_batch(
            [str(scenes)], 3000, out, cluster=cluster.address, log=lambda *_: None
        )

    thread = threading.Thread(target=batch)
    thread.start()
    pids = cluster.worker_pids()
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and time.monotonic() < deadline and thread.is_alive():
        busy = [w for w, tasks in cluster.client.processing().items() if tasks]
        if busy:
            time.sleep(0.5)  # let the run get going
            killed = pids[busy[0]]
            os.kill(killed, signal.SIGKILL)
        else:
            time.sleep(0.05)
    thread.join(240)
    assert killed is not None, "no worker was seen running a scene"
    batch = result["batch"]
    names = [r["name"] for r in batch["runs"]]
    assert names == ["pile0", "pile1", "pile2", "pile3"] and not batch["missing"]
    assert all(r["ok"] for r in batch["runs"]), [r["error"] for r in batch["runs"]]
    for name in names:
        assert json.loads((out / name / "summary.json").read_text())["steps"] == 3000


@pytest.mark.timeout(180)
def test_interrupted_batch_keeps_finished_runs_and_resumes(tmp_path, monkeypatch):
    """Ctrl-C while the second scene runs (in process): the first scene's record and
    batch.json are on disk; --resume runs only the other two."""
    import sim_tasks.studies.batch as batch_module

    scenes = write_scenes(tmp_path / "s", 3)
    out = tmp_path / "out"
    real = batch_module.run_one

    def interrupted_at_pile1(scene_ref, *args):
        if scene_ref.endswith("pile1.toml"):
            raise KeyboardInterrupt
        return real(scene_ref, *args)

    monkeypatch.setattr(batch_module, "run_one", interrupted_at_pile1)
    lines: list[str] = []
    with pytest.raises(KeyboardInterrupt):
        run_batch([str(scenes)], 3, out, log=lines.append)
    assert any("--resume runs the rest" in line for line in lines)
    batch = json.loads((out / "batch.json").read_text())
    assert [r["name"] for r in batch["runs"]] == ["pile0"] and batch["interrupted"]
    assert batch["missing"] == ["pile1", "pile2"]
    monkeypatch.setattr(batch_module, "run_one", real)
    lines.clear()
    done = run_batch([str(scenes)], 3, out, resume=True, log=lines.append)
    assert "resume: 1 of 3 runs already finished, skipped" in lines
    assert [r["name"] for r in done["runs"]] == ["pile0", "pile1", "pile2"]
    assert all(r["ok"] for r in done["runs"]) and not done["missing"]
