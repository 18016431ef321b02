"""Output folders: checked before compute, never mixed, written atomically."""

import json
import os

import numpy as np
import pytest

from sim_tasks.app.outputs import (
    OutputError,
    atomic_write,
    describe_files,
    hetsim_files,
    prepare_out,
    write_json,
)


def test_a_new_folder_is_created(tmp_path):
    out = prepare_out(tmp_path / "a" / "b")
    assert out.is_dir() and not list(out.iterdir())


def test_a_file_is_refused_before_anything_runs(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match=r"--out '.*f' is a file, not a folder"):
        prepare_out(tmp_path / "f")


def test_an_unwritable_folder_is_refused(tmp_path):
    if os.geteuid() == 0:
        target = "/proc/hetsim-out"  # root may write anywhere but /proc
    else:
        target = tmp_path / "ro"
        target.mkdir()
        target.chmod(0o500)
    with pytest.raises(OutputError, match="cannot be written"):
        prepare_out(target)


def test_an_earlier_run_is_refused_and_named(tmp_path):
    (tmp_path / "summary.json").write_text("{}")
    (tmp_path / "state.npz").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(OutputError) as info:
        prepare_out(tmp_path)
    message = str(info.value)
    assert "summary.json, state.npz" in message and "--force" in message
    assert "--resume" in message
    assert (tmp_path / "summary.json").exists()  # nothing was touched


def test_force_removes_hetsim_files_only(tmp_path):
    for name in ("summary.json", "timeline.json", "checkpoint.npz", "failed_state.npz"):
        (tmp_path / name).write_text("old")
    (tmp_path / "notes.txt").write_text("mine")
    prepare_out(tmp_path, force=True)
    assert hetsim_files(tmp_path) == []
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_resuming_from_the_folder_is_allowed_and_drops_a_stale_failure(tmp_path):
    for name in ("summary.json", "state.npz", "failed_state.npz"):
        (tmp_path / name).write_text("old")
    prepare_out(tmp_path, resume=tmp_path / "state.npz")
    assert (tmp_path / "state.npz").exists() and not (tmp_path / "failed_state.npz").exists()
    # resuming from another folder does not make this one free
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "summary.json").write_text("{}")
    with pytest.raises(OutputError):
        prepare_out(tmp_path / "b", resume=tmp_path / "state.npz")


def test_atomic_write_keeps_the_old_file_when_the_write_fails(tmp_path):
    path = write_json(tmp_path / "summary.json", {"a": 1})

    def broken(tmp):
        tmp.write_text('{"half')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, broken)
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary left


def test_describe_files_names_each_state_with_its_step(tmp_path):
    np.savez(tmp_path / "state.npz", step=np.int64(40))
    (tmp_path / "checkpoint.npz").write_bytes(b"not a zip")
    (tmp_path / "timeline.json").write_text("{}")
    assert describe_files(tmp_path) == (
        "timeline.json, state.npz (40 steps), checkpoint.npz (unreadable)"
    )
    assert describe_files(tmp_path / "nothing") == "no files"
