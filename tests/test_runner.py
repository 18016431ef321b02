"""Runs with checkpoints: resuming is bit-identical, failures keep the last good state."""

import json

import numpy as np
import pytest

from sim_tasks.app.cli import main
from sim_tasks.app.runner import RunFailed, run_scene
from sim_tasks.errors import CheckpointError
from sim_tasks.model.scene import load_scene, scene_from_dict
from sim_tasks.model.simulation import STATE_HANDLES

pytestmark = pytest.mark.timeout(300)


def state(path):
    with np.load(path) as z:
        return {k: z[k].copy() for k in STATE_HANDLES}, int(z["step"])


@pytest.mark.parametrize("mode", ["shared", "mapped", "copy"])
def test_resume_continues_bit_identically(tmp_path, mode):
    scene = load_scene("pile")
    run_scene(scene, 30, cpu_workers=2, mode=mode, out=tmp_path / "straight", progress=False)
    run_scene(
        scene, 17, cpu_workers=2, mode=mode, out=tmp_path / "a", checkpoint_every=10, progress=False
    )
    # resume from the periodic checkpoint (step 10), not from the end of the first run
    run_scene(
        scene,
        20,
        cpu_workers=1,
        mode=mode,
        out=tmp_path / "b",
        resume=tmp_path / "a" / "checkpoint.npz",
        progress=False,
    )
    straight, n1 = state(tmp_path / "straight" / "state.npz")
    resumed, n2 = state(tmp_path / "b" / "state.npz")
    assert n1 == n2 == 30
    for k in STATE_HANDLES:
        assert straight[k].tobytes() == resumed[k].tobytes(), k


def test_resume_from_the_command_line(tmp_path, capsys):
    a, b, c = (str(tmp_path / x) for x in "abc")
    assert main(["run", "--scene", "pile", "--steps", "12", "--out", a]) == 0
    assert (
        main(["run", "--scene", "pile", "--steps", "8", "--out", b, "--resume", f"{a}/state.npz"])
        == 0
    )
    assert main(["run", "--scene", "pile", "--steps", "20", "--out", c]) == 0
    for k in STATE_HANDLES:
        assert state(f"{b}/state.npz")[0][k].tobytes() == state(f"{c}/state.npz")[0][k].tobytes()


def test_a_checkpoint_of_another_configuration_is_refused(tmp_path):
    run_scene(load_scene("pile"), 3, cpu_workers=1, out=tmp_path, progress=False)
    other = load_scene("binary")
    with pytest.raises(CheckpointError, match=r"belongs to another configuration \(.*n_small"):
        run_scene(other, 3, cpu_workers=1, resume=tmp_path / "state.npz", progress=False)
    with pytest.raises(CheckpointError, match="does not exist"):
        run_scene(other, 3, cpu_workers=1, resume=tmp_path / "nope.npz", progress=False)


EXPLODE = {
    "name": "explode",
    "box": {"width": 0.04, "height": 0.04},
    "material": {"stiffness": 50.0, "restitution": 0.3, "density": 1.0},
    "small": {"radius": 0.001, "count": 120, "packing": 0.7, "seed": 3, "speed": 0.1},
    # 1.6 times a single contact's stability limit (2.5e-4 s), 6.4 times the bound
    "time": {"dt": 4e-4, "allow_unsafe_dt": True},
}


def exploding_scene():
    """dt over the stability limit, allowed knowingly: contacts blow up within steps."""
    return scene_from_dict(EXPLODE)


def test_guard_stops_a_blow_up_and_keeps_the_last_good_state(tmp_path, capsys):
    with pytest.raises(RunFailed) as info:
        run_scene(
            exploding_scene(), 400, cpu_workers=2, out=tmp_path, checkpoint_every=2, progress=False
        )
    err = info.value
    message = str(err)
    assert "small disc" in message and "after step" in message
    assert any(q in message for q in ("overlap", "wall depth", "not finite", "energy"))
    path, good_step = err.checkpoint
    saved, step = state(path)
    assert step == good_step and step > 0
    assert all(np.isfinite(saved[k]).all() for k in STATE_HANDLES)
    # the kept state passes the guard: it continues until the blow-up
    with pytest.raises(RunFailed):
        run_scene(exploding_scene(), 400, cpu_workers=1, resume=path, progress=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "error" in summary and summary["steps"] == err.result.simulation.steps_done
    assert (tmp_path / "failed_state.npz").exists() and (tmp_path / "timeline.json").exists()


def test_guard_failure_from_the_command_line_is_one_clear_message(tmp_path, capsys):
    scene = tmp_path / "explode.toml"
    scene.write_text(
        'name = "explode"\n[box]\nwidth = 0.04\nheight = 0.04\n'
        "[material]\nstiffness = 50.0\nrestitution = 0.3\ndensity = 1.0\n"
        "[small]\nradius = 0.001\ncount = 120\npacking = 0.7\nseed = 3\nspeed = 0.1\n"
        "[time]\ndt = 4e-4\nallow_unsafe_dt = true\n"
    )
    assert (
        main(
            [
                "run",
                "--scene",
                str(scene),
                "--steps",
                "400",
                "--checkpoint-every",
                "2",
                "--out",
                str(tmp_path / "out"),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert "last good state:" in err and "checkpoint.npz" in err
    assert "Traceback" not in err


# -- resume: every damaged or foreign checkpoint is refused by name ------------------------


@pytest.fixture(scope="module")
def good_checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("good")
    run_scene(load_scene("pile"), 4, cpu_workers=1, out=out, progress=False)
    with np.load(out / "state.npz") as z:
        return out / "state.npz", {k: z[k] for k in z.files}


def rewrite(path, arrays, **changes):
    np.savez(path, **{**arrays, **changes})
    return path


def resume_error(path):
    with pytest.raises(CheckpointError) as info:
        run_scene(load_scene("pile"), 2, cpu_workers=1, resume=path, progress=False)
    return str(info.value)


def test_a_truncated_checkpoint_is_refused(tmp_path, good_checkpoint):
    path, _ = good_checkpoint
    cut = tmp_path / "cut.npz"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert "is not a hetsim checkpoint" in resume_error(cut)


def test_a_checkpoint_with_a_bad_step_is_refused(tmp_path, good_checkpoint):
    _, arrays = good_checkpoint
    for step in (np.int64(-5), np.float64(3.0), np.arange(2)):
        message = resume_error(rewrite(tmp_path / "s.npz", arrays, step=step))
        assert "step must be a non-negative integer, got" in message


def test_a_checkpoint_with_arrays_of_another_shape_or_dtype_is_refused(tmp_path, good_checkpoint):
    _, arrays = good_checkpoint
    wider = arrays["pos_s"].astype(np.float64)
    message = resume_error(rewrite(tmp_path / "d.npz", arrays, pos_s=wider))
    assert "pos_s is float64[120, 2], this scene needs float32[120, 2]" in message
    message = resume_error(rewrite(tmp_path / "n.npz", arrays, vel_L=arrays["vel_L"][:2]))
    assert "vel_L is float32[2, 2]" in message
    shorter = {k: v for k, v in arrays.items() if k != "ids_s"}
    assert "ids_s" in resume_error(rewrite(tmp_path / "m.npz", shorter))


def test_resume_says_where_it_starts(tmp_path, capsys, good_checkpoint):
    path, _ = good_checkpoint
    argv = ["run", "--scene", "pile", "--steps", "2", "--no-progress", "--resume", str(path)]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    assert f"resumed from {path} after 4 steps" in capsys.readouterr().err
    assert json.loads((tmp_path / "summary.json").read_text())["step_reached"] == 6


def test_the_summary_states_the_runs_description_and_its_warm_up(tmp_path):
    result = run_scene(load_scene("pile"), 3, cpu_workers=1, progress=False)
    run, summary = result.timeline.run, result.summary
    assert (summary["scene"], summary["mode"], summary["memory"]) == (
        run.scene,
        run.mode,
        run.memory,
    )
    assert summary["cpu_workers"] == run.cpu_workers == 1
    assert summary["dt_s"] == run.dt_s == result.simulation.dt
    assert summary["precision"] == run.precision and summary["device"] == run.device
    assert summary["particles"] == {"small": 120, "large": 4}
    assert run.extra == {}  # every fact the run stated has its field, once
    assert summary["warmup_steps"] == 1 and summary["steps_measured"] == 2  # warmup_steps(3)
