"""sim_tasks.model.stepgraph: the step graph from the scene alone, the same graph the bound
Simulation runs, kernel declarations that match the kernels, and no device needed."""

import json
import os
import re
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from simscenes import dense_scene, gas_scene, large_only_scene

from kernels import opencl as cl_kernels
from sim_tasks.app.cli import main
from sim_tasks.app.drawing import step_graph_text
from sim_tasks.model.scene import load_scene
from sim_tasks.model.simulation import Simulation
from sim_tasks.model.stepgraph import DeviceLayout, StepGraph
from sim_tasks.studies.prediction import preset_names
from taskgraph import GraphError, In, InOut, Out, Unused
from taskgraph.scheduler import describe_graph

pytestmark = pytest.mark.timeout(300)


def _no_guard(scene):
    return replace(scene, checks=replace(scene.checks, guard=False))


#: (scene, workers, Simulation options): every phase on and off, both precisions, the
#: three memory modes, compensation off.
CASES = {
    "paper-3": (lambda: load_scene("paper"), 3, {}),
    "pile-2": (lambda: load_scene("pile"), 2, {}),
    "wall-1": (lambda: load_scene("wall"), 1, {}),
    "binary-4": (lambda: load_scene("binary"), 4, {}),
    "small-only-unsorted": (lambda: gas_scene(large=False, sort=False), 2, {}),
    "float64": (lambda: gas_scene("float64"), 3, {}),
    "uncompensated": (lambda: gas_scene(), 3, {"compensate": False}),
    "no-guard-mapped": (lambda: _no_guard(dense_scene(sort=False)), 5, {"mode": "mapped"}),
    "copy": (lambda: dense_scene(), 3, {"mode": "copy"}),
}


def rows(graph):
    return [
        (t.name, t.affinity.value, t.reads, t.writes, t.after, t.cost_hint, t.meta) for t in graph
    ]


@pytest.mark.parametrize("case", CASES)
def test_the_device_free_graph_is_the_bound_simulations(device, case):
    make, workers, options = CASES[case]
    scene = make()
    sim = Simulation(scene, cpu_workers=workers, device=device, **options)
    compensate = options.get("compensate", True)
    steps = StepGraph(scene, workers, compensate, DeviceLayout.of(device))
    assert rows(steps.graph) == rows(sim.graph)
    assert steps.graph.swaps == sim.graph.swaps
    specs = {name: (spec.shape, spec.dtype) for name, spec in steps.handles.items()}
    assert specs == {name: (a.shape, a.dtype) for name, a in sim.data.items()}
    assert steps.describe() == describe_graph(sim.graph, sim.data)
    # Without a device, with the device's layout, the graph is the same; only the scan's
    # partial sums and the grid's rows of counts (one per compute unit) may differ.
    shape = DeviceLayout.of(device).shape
    free = StepGraph(scene, workers, compensate, DeviceLayout(shape, cl_kernels.MAX_GROUP_SIZE))
    assert rows(free.graph) == rows(sim.graph) and free.graph.swaps == sim.graph.swaps
    assert set(free.handles) == set(steps.handles)
    sized = ("scan_sum", "chunk_count")
    assert {k: v for k, v in free.handles.items() if k not in sized} == {
        k: v for k, v in steps.handles.items() if k not in sized
    }


#: The GPU tasks' reads and writes as they were listed by hand before the kernel
#: arguments were declared (compensated float32; uncompensated drops the ``_lo`` handles).
GPU_ACCESS = {
    # the "blocks" build's; the "chunks" build writes chunk_count for its three scratch handles
    "build_grid": (
        ["pos_s"],
        ["cell_of", "rank_in_cell", "cell_count", "cell_start", "scan_sum"]
        + ["scattered_idx", "sorted_idx"],
    ),
    "collide_ss": (
        ["pos_s", "pos_s_lo", "vel_s", "cell_start", "sorted_idx"],
        ["force_ss", "nearest_s"],
    ),
    "nearest_chunks": (["nearest_s", "ids_s"], ["nearest_min", "nearest_disc"]),
    "integrate_small": (
        ["pos_s", "pos_s_lo", "vel_s", "force_ss", "force_ls", "perm", "ids_s"],
        ["pos_s_next", "pos_s_lo_next", "vel_s_next", "ids_s_next"],
    ),
}


@pytest.mark.parametrize("layout", [DeviceLayout(), DeviceLayout("groups", 128, 8)])
@pytest.mark.parametrize("compensate", [True, False])
def test_derived_reads_and_writes_are_the_hand_written_ones(layout, compensate):
    steps = StepGraph(load_scene("paper"), 3, compensate, layout)
    keep = (lambda h: True) if compensate else (lambda h: "_lo" not in h)
    access = dict(GPU_ACCESS)
    if layout.shape == "chunks":
        grid_writes = ["cell_of", "chunk_count", "scan_sum", "cell_start", "sorted_idx"]
        access["build_grid"] = (["pos_s"], grid_writes)
    for name, (reads, writes) in access.items():
        task = steps.graph[name]
        assert list(task.reads) == [h for h in reads if keep(h)], name
        assert list(task.writes) == [h for h in writes if keep(h)], name
    swaps = [("pos_s", "pos_s_next"), ("vel_s", "vel_s_next"), ("ids_s", "ids_s_next")]
    assert steps.graph.swaps == swaps + ([("pos_s_lo", "pos_s_lo_next")] if compensate else [])


def test_only_the_phases_a_scene_needs_are_built():
    assert StepGraph(_no_guard(gas_scene(large=False, sort=False)), 2).graph.names == [
        "build_grid",
        "collide_ss",
        "integrate_small",
    ]
    steps = StepGraph(large_only_scene(), 2)
    assert steps.graph.names == ["guard", "collide_ll", "integrate_large"] and not steps.kernels


def test_a_gpu_layout_builds_the_grid_by_atomics_and_work_groups_with_the_same_tasks():
    """The same tasks, reads and writes but for the grid build's scratch handles."""
    scene = load_scene("paper")
    chunks = StepGraph(scene, 3, layout=DeviceLayout("chunks", 1, 4))
    groups = StepGraph(scene, 3, layout=DeviceLayout("groups", 256, 80))
    scratch = {"chunk_count", "rank_in_cell", "cell_count", "scattered_idx", "scan_sum"}

    def without_scratch(graph):
        return [(*r[:3], tuple(h for h in r[3] if h not in scratch), *r[4:]) for r in rows(graph)]

    assert without_scratch(chunks.graph) == without_scratch(groups.graph)
    assert [c.kernel for c in chunks.kernels["build_grid"]] == [
        "count_chunks",
        "chunk_totals",
        "chunk_scan",
        "scatter_chunks",
    ]
    assert chunks.handles["chunk_count"].shape == (4 * chunks.n_cells,)  # a row per unit
    assert [c.kernel for c in groups.kernels["build_grid"]] == [
        "count_cells",
        "scan_blocks",
        "add_block_offsets",
        "scatter",
        "order_cells",
    ]
    assert [c.kernel for c in groups.kernels["nearest_chunks"]] == ["nearest_blocks"]
    assert groups.handles["scan_sum"].shape == (cl_kernels.n_scan_blocks(groups.n_cells, 256),)


def _kernel_parameters() -> dict[str, list[str]]:
    """Each kernel's parameter declarations, from the OpenCL source."""
    source = re.sub(r"/\*.*?\*/", "", cl_kernels.program_source(), flags=re.S)
    # __kernel, maybe attributes (a required work-group size), void, the name, (params)
    found = re.findall(r"__kernel\b[^;{]*?\bvoid\s+(\w+)\s*\(([^)]*)\)", source)
    return {name: [p.strip() for p in params.split(",")] for name, params in found}


@pytest.mark.parametrize("layout", [DeviceLayout(), DeviceLayout("groups", 128, 8)])
@pytest.mark.parametrize("compensate", [True, False])
def test_each_declared_argument_matches_the_kernels_parameter(layout, compensate):
    """Buffers where the kernel takes ``__global`` pointers and scalars elsewhere; a
    buffer the kernel writes is not ``const``."""
    kernels = _kernel_parameters()
    steps = StepGraph(load_scene("paper"), 3, compensate, layout)
    checked = 0
    for task, calls in steps.kernels.items():
        for call in calls:
            params = kernels[call.kernel]
            assert len(call.args) == len(params), (task, call.kernel)
            for arg, param in zip(call.args, params, strict=True):
                where = (task, call.kernel, param)
                if isinstance(arg, Out | InOut):
                    assert "__global" in param and "const" not in param.split("*")[0], where
                elif isinstance(arg, In | Unused):
                    assert "__global" in param, where
                else:
                    assert "__global" not in param and isinstance(arg, np.generic), where
                checked += 1
    assert checked > 60


def test_the_step_graph_needs_no_opencl(monkeypatch):
    import pyopencl as cl

    def refuse(*args, **kwargs):
        raise AssertionError("the step graph touched OpenCL")

    for name in ("get_platforms", "Context", "Program", "Kernel"):
        monkeypatch.setattr(cl, name, refuse)
    steps = StepGraph(load_scene("paper"), 3)
    assert "build_grid" in steps.graph.names
    for mode in ("none", "mapped", "copy"):
        assert "flowchart TD" in step_graph_text(load_scene("paper"), 3, mode=mode)
    with pytest.raises(GraphError, match="not bound to a device"):
        steps.graph["build_grid"].fn(None)


_NO_PLATFORM = """\
import os
import pyopencl  # sets PYOPENCL_HOME, where its ICD loader looks for its bundled PoCL
os.environ["PYOPENCL_HOME"] = os.environ["OCL_ICD_VENDORS"]  # read at the first call
"""


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_graph_and_replay_work_without_an_opencl_platform_and_run_says_why_not(tmp_path):
    """In processes whose ICD loader finds no OpenCL platform: ``hetsim graph`` draws the
    graph it draws here, ``hetsim replay`` rebuilds a recording's graph for another
    worker count, and ``hetsim run`` fails in one line naming the missing platform."""
    recorded = tmp_path / "recorded"
    argv = ["run", "--scene", "pile", "--steps", "4", "--cpu-workers", "2", "--no-progress"]
    assert main([*argv, "--out", str(recorded)]) == 0
    empty, shim = tmp_path / "no-icd", tmp_path / "shim"
    empty.mkdir()
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(_NO_PLATFORM)
    env = {**os.environ, "OCL_ICD_VENDORS": str(empty), "PYTHONPATH": str(shim)}
    env.pop("PYOPENCL_CTX", None)

    def hetsim(*args):
        command = [sys.executable, "-m", "sim_tasks.app.cli", *args]
        return subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)

    probe = subprocess.run(
        [sys.executable, "-c", "import pyopencl as cl; cl.get_platforms()"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert probe.returncode != 0 and "PLATFORM_NOT_FOUND" in probe.stderr

    for mode in ("none", "copy"):
        drawn = hetsim("graph", "--scene", "paper", "--mode", mode)
        assert drawn.returncode == 0, drawn.stderr
        assert drawn.stdout == step_graph_text(load_scene("paper"), 3, mode=mode) + "\n"
    shared = hetsim("graph", "--scene", "paper", "--mode", "shared")
    assert shared.returncode == 2 and "no OpenCL platform found" in shared.stderr
    assert shared.stderr.startswith("hetsim graph: error: --mode shared draws the device's")
    assert len(shared.stderr.strip().splitlines()) == 1

    out = tmp_path / "predicted"
    replayed = hetsim(
        "replay",
        str(recorded / "timeline.json"),
        "--machine",
        preset_names()[0],
        "--cpu-workers",
        "3",
        "--out",
        str(out),
    )
    assert replayed.returncode == 0, replayed.stderr
    run = json.loads((out / "timeline.json").read_text())["run"]
    assert run["replay"]["graph_rebuilt_for_workers"] is True
    assert "collide_ls[2]" in [t["name"] for t in run["structure"]["tasks"]]

    run_out = str(tmp_path / "run")
    run = hetsim("run", "--scene", "paper", "--steps", "1", "--no-progress", "--out", run_out)
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.startswith("hetsim run: error: no OpenCL platform found")
    assert len(run.stderr.strip().splitlines()) == 1


def test_a_recorded_layout_rebuilds_the_recorded_graph():
    """The layout a run recorded, or for an older recording the one its handles show:
    the rebuilt graph has the recorded grid build (a GPU's recording stays a GPU's)."""
    scene = load_scene("paper")
    for layout in (DeviceLayout("chunks", 1, 4), DeviceLayout("blocks", 256, 80)):
        recorded = StepGraph(scene, 3, layout=layout).describe()
        for given in (layout.as_dict(), None):  # recorded, or read off the handles
            rebuilt = DeviceLayout.recorded(given, recorded["handles"])
            assert rebuilt.shape == layout.shape
            assert StepGraph(scene, 3, layout=rebuilt).describe()["tasks"] == recorded["tasks"]
        if layout.shape == "chunks":
            assert DeviceLayout.recorded(None, recorded["handles"]) == layout
    with pytest.raises(GraphError, match="grid_layout: expected shape, group and compute_units"):
        DeviceLayout.recorded({"shape": "chunks"}, {})
