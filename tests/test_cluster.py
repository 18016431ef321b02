"""sim_tasks.studies.cluster: where a study's runs go, and a sweep on a local Dask
cluster of 2 worker processes giving what it gives in process (errors included)."""

from __future__ import annotations

import sys

import pytest

from sim_tasks.errors import OptionError, SceneError
from sim_tasks.model.scene import load_scene, scene_from_dict
from sim_tasks.studies.cluster import (
    INSTALL_HINT,
    InProcessPool,
    Run,
    StudyRunFailed,
    open_pool,
    raise_failure,
    thread_env,
)
from sim_tasks.studies.sweep import run_sweep

pytest.importorskip("distributed")

#: A grid small enough for a test: one time step, both precisions, sort on.
GRID = {
    "steps_per_contact": (10,),
    "precisions": ("float32", "float64"),
    "sorts": (True,),
    "horizon": 1.0,
    "warmup": 2.0,
    "cost_steps": 3,
    "phases": 2,
    "log": lambda *_: None,
}


@pytest.fixture(scope="module")
def pool():
    with open_pool(workers=2) as p:
        yield p


def _environment():
    import os

    import numba

    return (
        os.environ.get("POCL_MAX_PTHREAD_COUNT"),
        os.environ.get("OMP_NUM_THREADS"),
        numba.get_num_threads(),
    )


def _fail(kind: str):
    if kind == "scene":
        raise SceneError("scene 'x': box.width must be positive, got -1")
    raise ZeroDivisionError("boom")


def test_thread_env_shares_the_cores():
    env = thread_env(2, cores=8)
    assert env["POCL_MAX_PTHREAD_COUNT"] == env["NUMBA_NUM_THREADS"] == "4"
    assert env["OMP_NUM_THREADS"] == "4"
    assert thread_env(4, cores=2)["POCL_MAX_PTHREAD_COUNT"] == "1"


def test_in_process_reports_failures_and_goes_on():
    runs = [Run("a", _fail, ("scene",)), Run("b", sum, ([1, 2],)), Run("c", _fail, ("zero",))]
    outcomes = {o.key: o for o in InProcessPool().run(runs)}
    assert outcomes["b"].value == 3 and outcomes["b"].ok
    assert outcomes["a"].error == "SceneError: scene 'x': box.width must be positive, got -1"
    assert outcomes["c"].error.startswith("ZeroDivisionError: boom (at test_cluster.py:")
    assert outcomes["b"].machine["runs_sharing_cores"] == 1
    with pytest.raises(SceneError, match="box.width"):
        raise_failure(outcomes["a"])
    outcomes["c"].exception = None
    with pytest.raises(StudyRunFailed, match="run 'c' failed: ZeroDivisionError"):
        raise_failure(outcomes["c"])


@pytest.mark.parametrize(
    ("workers", "cluster", "words"),
    [
        (2, "tcp://127.0.0.1:1", "cannot go with --cluster"),
        (None, "somewhere", "expected 'local' or a scheduler address"),
    ],
)
def test_bad_cluster_options_are_one_line(workers, cluster, words):
    with pytest.raises(OptionError, match=words):
        open_pool(workers, cluster)


def test_missing_dask_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(OptionError, match=r"pip install hetsim\[dask\]"):
        open_pool(workers=2)
    assert INSTALL_HINT == "pip install hetsim[dask]"


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_local_workers_have_their_share_of_the_cores(pool):
    import os

    share = str(max(1, (os.cpu_count() or 1) // 2))
    found = pool.client.run(_environment)
    assert len(found) == 2
    assert set(found.values()) == {(share, share, int(share))}
    outcome = next(iter(pool.run([Run("env", _environment)])))
    assert outcome.machine["runs_sharing_cores"] == 2


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sweep_on_a_cluster_measures_the_same_errors(pool):
    scene = load_scene("pile")
    here = run_sweep(scene, **GRID)
    there = run_sweep(scene, pool=pool, **GRID)
    timing = ("step_ms", "step_ms_p10", "step_ms_p90", "step_ms_blocks", "ms_per_sim_s")
    assert [{k: v for k, v in s.items() if k not in timing} for s in here["settings"]] == [
        {k: v for k, v in s.items() if k not in timing} for s in there["settings"]
    ]
    assert here["probes"] == there["probes"]
    assert "local Dask cluster" in there["ran_on"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sweep_on_a_cluster_fails_as_in_process(pool):
    """A box too narrow for the sweep's elastic gas: the same SceneError either way."""
    narrow = scene_from_dict(
        {
            "name": "narrow",
            "gravity": [0.0, -9.81],
            "box": {"width": 0.005, "height": 0.04},
            "material": {"stiffness": 50.0, "restitution": 0.3, "density": 1.0},
            "small": {"radius": 0.001, "positions": [[0.0025, 0.01]], "velocities": [[0, 0]]},
        }
    )
    grid = {**GRID, "warmup": 0.0}
    with pytest.raises(SceneError) as here:
        run_sweep(narrow, **grid)
    with pytest.raises(SceneError) as there:
        run_sweep(narrow, pool=pool, **grid)
    assert str(here.value) == str(there.value)
    assert "too small for an elastic gas" in str(there.value)
