"""``sim_tasks.studies.prediction``: the replay model checked exactly on recordings with known,
synthetic costs (hand-built timelines, predicted step times computed by hand), and the
structural facts of a recording made here (metadata, inserted copies, rebuilt plans, the
presets and the ``hetsim replay`` files).

No test here compares a prediction with a measured run: that validation depends on the
machine and its load, and is the ``replay`` section of ``hetsim bench``
(docs/benchmarks.md)."""

import argparse
import dataclasses
import json
import os

import pytest

from profiles import Timeline, fit_costs
from profiles.run import InsertedTask, RunDescription
from profiles.timeline import Event
from sim_tasks.app.cli import add_replay_parser
from sim_tasks.app.runner import run_scene
from sim_tasks.bench.scenes import replay_scene
from sim_tasks.errors import InputFileError, MachineError
from sim_tasks.model.simulation import Simulation
from sim_tasks.studies.prediction import (
    THIS_MACHINE_LINK,
    cmd_replay,
    figure4_predictions,
    fit_timeline,
    load_machine,
    predicted_panels,
    preset_names,
    replay_timeline,
)
from taskgraph import Link, Machine, plan_replay

pytestmark = pytest.mark.timeout(300)

US = 1_000  # ns
#: A timeline's resolution (1 ns) in ms: predicted step times (ms) are compared to the
#: hand-computed ones within it, since every span's ends are rounded to integer ns.
NS = 1e-6

# -- a synthetic recording with known costs ------------------------------------------------
#: A step graph shaped like the simulation's: a grid kernel, a CPU task independent of it,
#: two CPU tasks that need the grid, and an integration kernel that needs all three.
GRAPH = {
    "name": "synthetic",
    "tasks": [
        {"name": "grid", "affinity": "gpu", "reads": ["pos"], "writes": ["cells"], "after": []},
        {"name": "keys", "affinity": "cpu", "reads": ["pos"], "writes": ["keys"], "after": []},
        {
            "name": "collide_a",
            "affinity": "cpu",
            "reads": ["cells", "pos"],
            "writes": ["fa"],
            "after": [],
        },
        {
            "name": "collide_b",
            "affinity": "cpu",
            "reads": ["cells", "pos"],
            "writes": ["fb"],
            "after": [],
        },
        {
            "name": "integrate",
            "affinity": "gpu",
            "reads": ["fa", "fb", "keys"],
            "writes": ["vel"],
            "after": [],
        },
    ],
    # [bytes, rows]: what a copy of each handle moves
    "handles": {
        "pos": [800_000, 100_000],
        "cells": [1_000_000, 1000],
        "keys": [100_000, 1000],
        "fa": [200_000, 1000],
        "fb": [200_000, 1000],
        "vel": [800_000, 100_000],
    },
}
LANES = ["gpu-control", "cpu-worker-0", "cpu-worker-1", "cpu-worker-2", "opencl-queue"]
#: The known costs, µs: grid dispatch 100 then 2000 on the device (its command starts as
#: its dispatch ends: launch 100 after the dispatch's start), collide_a 1000, collide_b
#: 1500, integrate dispatch 100 then 500 on the device; keys as given per step. Overheads:
#: a worker released by the wait starts 30 after it, the control thread woken by a CPU
#: task acts 20 after it; everything else abuts (zero overhead).
WORKER_WAKE, CONTROL_WAKE = 30, 20


def synthetic_step(step, t0, keys_us):
    """One recorded step on 3 workers in svm (zero-copy, nothing inserted) memory, as the
    threaded executor records it, from ``t0`` (ns); returns its events and its end (ns).

    control  | grid dispatch 0-100 | wait grid 100-2100 | idle | integrate dispatch | wait |
    queue    |      grid 100-2100                        |      integrate L+120-L+620  |
    worker 0 | keys 0-K
    worker 1 | idle (grid) 0-2130 | collide_a 2130-3130
    worker 2 | idle (grid) 0-2130 | collide_b 2130-3630
    where L is the later of keys' and collide_b's ends and the dispatch starts at L + 20.
    """
    last = max(3630, keys_us)
    released_by = "keys" if keys_us > 3630 else "collide_b"
    end = last + CONTROL_WAKE + 100 + 500

    def ev(lane, task, kind, a, b, detail=""):
        return Event(step, lane, task, kind, t0 + a * US, t0 + b * US, detail)

    events = [
        ev(0, "grid", "dispatch", 0, 100),
        ev(0, "grid", "wait", 100, 2100, "grid"),
        ev(0, "integrate", "idle", 2100, last + CONTROL_WAKE, released_by),
        ev(0, "integrate", "dispatch", last + CONTROL_WAKE, last + CONTROL_WAKE + 100),
        ev(0, "integrate", "wait", last + CONTROL_WAKE + 100, end, "integrate"),
        ev(4, "grid", "gpu_kernel", 100, 2100),
        ev(4, "integrate", "gpu_kernel", last + CONTROL_WAKE + 100, end),
        ev(1, "keys", "cpu", 0, keys_us),
        ev(1, "", "idle", keys_us, end, "step end"),
        ev(2, "collide_a", "idle", 0, 2100 + WORKER_WAKE, "grid"),
        ev(2, "collide_a", "cpu", 2100 + WORKER_WAKE, 3100 + WORKER_WAKE),
        ev(2, "", "idle", 3100 + WORKER_WAKE, end, "step end"),
        ev(3, "collide_b", "idle", 0, 2100 + WORKER_WAKE, "grid"),
        ev(3, "collide_b", "cpu", 2100 + WORKER_WAKE, 3600 + WORKER_WAKE),
        ev(3, "", "idle", 3600 + WORKER_WAKE, end, "step end"),
    ]
    return events, t0 + end * US


def synthetic_recording(keys_us=(2500,) * 6, graph=GRAPH, lanes=LANES, step=synthetic_step):
    """A timeline of ``len(keys_us)`` steps, back to back (step 0 is the fit's warm-up)."""
    events, steps, t = [], [], 10**12
    for number, k in enumerate(keys_us):
        evs, end = step(number, t, k)
        events += evs
        steps.append((number, t, end))
        t = end
    events.sort(key=lambda e: (e.start_ns, e.lane))
    roles = ["control", *["worker"] * (len(lanes) - 2), "queue"]
    meta = {
        "memory": "svm",
        "mode": "shared",
        "device": "a synthetic device",  # not PoCL's: fitted as if every thread had a core
        "cpu_workers": len(lanes) - 2,
        "graph": graph,
        "tasks": {t["name"]: t["affinity"] for t in graph["tasks"]},
        "inserted": [],
        "lane_roles": dict(zip(lanes, roles, strict=True)),
    }
    return Timeline(
        lanes,
        events,
        steps,
        graph=graph["name"],
        executor="threaded",
        run=RunDescription.from_meta(meta),
    )


def step_ms(tl):
    return [(end - start) * 1e-6 for _, start, end in tl.steps]


def predicted_ms(recording, machine=None, **replay_args):
    """Every predicted step (ms) of ``recording`` replayed on ``machine`` (default: a
    machine that changes nothing); they must all be equal."""
    tl = replay_timeline(recording, machine or Machine(name="same"), **replay_args)
    steps = step_ms(tl)
    assert steps == pytest.approx([steps[0]] * len(steps), abs=1.01 * NS), steps
    return steps[0], tl


def test_the_fit_recovers_the_synthetic_costs():
    costs = fit_timeline(synthetic_recording())
    medians = {name: tc.median_us for name, tc in costs.tasks.items()}
    assert medians == pytest.approx(
        {"grid": 2000, "keys": 2500, "collide_a": 1000, "collide_b": 1500, "integrate": 500},
        abs=1e-9,
    )
    for gpu in ("grid", "integrate"):
        assert costs.tasks[gpu].dispatch_us[6] == pytest.approx(100, abs=1e-9)
        assert costs.tasks[gpu].launch_us == pytest.approx(100, abs=1e-9)
    ov = costs.overheads
    assert ov.worker_wake_s == pytest.approx(WORKER_WAKE * 1e-6, abs=1e-15)
    assert ov.control_wake_s == pytest.approx(CONTROL_WAKE * 1e-6, abs=1e-15)
    others = [
        ov.control_start_s,
        ov.control_gap_s,
        ov.wait_blocked_s,
        ov.record_per_command_s,
        ov.command_gap_s,
        ov.step_gap_s,
    ]
    assert others == [0.0] * len(others)
    assert costs.link is None and "no copies" in costs.link_note


@pytest.mark.parametrize("workers", [3, 2])
def test_replayed_as_recorded_it_predicts_the_recorded_step(workers):
    # collide_b (2130-3630) is the longest path; keys (0-2500) finishes before it on its
    # own worker; with 2 workers collide_a waits for keys' worker (2500-3500), off the
    # critical path: 3630 + 20 + 100 + 500 = 4250 us either way
    rec = synthetic_recording()
    assert step_ms(rec) == pytest.approx([4.25] * 6, rel=1e-12)
    ms, tl = predicted_ms(rec, cpu_workers=workers)
    assert ms == pytest.approx(4.25, abs=NS)
    assert tl.run.cpu_workers == workers and tl.run.memory == "svm"
    assert tl.run.replay["unmodelled"] == {} and tl.run.inserted == ()


def test_one_worker_runs_the_cpu_tasks_one_after_another():
    # keys 0-2500, collide_b 2500-4000, collide_a 4000-5000 (no gap between a worker's
    # tasks was recorded), control wakes 20 later, integrate's dispatch 100 and kernel 500
    ms, tl = predicted_ms(synthetic_recording(), cpu_workers=1)
    assert ms == pytest.approx(5.62, abs=NS)
    assert tl.lanes == ["gpu-control", "cpu-worker-0", "opencl-queue"]
    assert tl.run.replay["graph_rebuilt_for_workers"] is False  # not a simulation's


def test_faster_kernels_shorten_the_grid_and_the_integration():
    # gpu_speed 2: grid 100-1100, collides 1130-2130 and 1130-2630; keys 0-2500 ends first;
    # integrate dispatched at 2650-2750, its kernel 250: 3000 us
    ms, _ = predicted_ms(synthetic_recording(), Machine(name="fast-gpu", gpu_speed=2.0))
    assert ms == pytest.approx(3.0, abs=NS)


def test_copy_mode_with_a_known_link():
    rec = synthetic_recording()
    plan = plan_replay(GRAPH, "copy")
    assert [(s.name, s.kind, s.handle, s.before) for s in plan.inserted] == [
        ("d2h:cells", "d2h", "cells", "collide_a"),
        ("h2d:fa", "h2d", "fa", "integrate"),
        ("h2d:fb", "h2d", "fb", "integrate"),
        ("h2d:keys", "h2d", "keys", "integrate"),
    ]
    # 1 GB/s + 10 us: cells 1 MB 1010 us, keys 0.1 MB 110 us, fa and fb 0.2 MB 210 us each;
    # the recording had no copies, so each copy's dispatch costs its median kernel
    # dispatch, 100 us. Control: grid 0-100, d2h:cells 100-200, wait to 3110. Device: grid
    # 100-2100, d2h:cells 2100-3110; collides 3140-4140 and 3140-4640; h2d:keys dispatched
    # 3110-3210 (once the wait returns), copied 3210-3320; h2d:fa dispatched 4160-4260
    # (control woken 20 after collide_a), copied 4260-4470; h2d:fb dispatched 4660-4760,
    # copied 4760-4970; integrate dispatched 4760-4860, its kernel after h2d:fb: 4970-5470.
    ms, tl = predicted_ms(rec, Machine(name="link", link=Link(1.0, 10.0)), mode="copy")
    assert ms == pytest.approx(5.47, abs=NS)
    copies = {e.task: e.duration_ns for e in tl.events if e.kind == "copy" and e.step == 2}
    assert copies == {
        "d2h:cells": 1_010_000,
        "h2d:keys": 110_000,
        "h2d:fa": 210_000,
        "h2d:fb": 210_000,
    }
    assert tl.run.memory == "copy" and tl.run.replay["link_source"] == "machine"
    dispatches = {e.task: e.duration_ns for e in tl.events if e.kind == "dispatch" and e.step == 2}
    assert {dispatches[s.name] for s in plan.inserted} == {100_000}
    assert tl.run.replay["unmodelled"] == {}
    terms = tl.run.replay["dispatch_terms"]
    assert set(terms) == {s.name for s in plan.inserted}
    assert all("median kernel dispatch, 100.0 us" in t for t in terms.values())


def test_a_discrete_gpu_preset_predicts_copy_mode_over_its_link():
    # pcie2-x16: no zero-copy (so copy mode), 6 GB/s + 10 us, 4 host cores for at most 4
    # busy threads (no sharing), each copy dispatched in 100 us (the median kernel
    # dispatch): d2h:cells 176.667 us (2100-2276.667), collides from 2306.667; h2d:keys
    # when keys ends (+20: 2520); h2d:fb dispatched at 3826.667-3926.667, copied to 3970,
    # integrate dispatched 3926.667-4026.667, its kernel 4026.667-4526.667
    ms, tl = predicted_ms(synthetic_recording(), "pcie2-x16")
    assert tl.run.memory == "copy"
    copy_ms = (1e6 / 6e9 + 10e-6) * 1e3  # d2h:cells
    assert ms == pytest.approx(2.1 + copy_ms + 0.03 + 1.5 + 0.02 + 0.1 + 0.6, abs=NS)


def test_mapped_zero_copy_with_a_known_map_time():
    plan = plan_replay(GRAPH, "mapped")
    assert [(s.name, s.before) for s in plan.inserted] == [
        ("unmap:cells", "grid"),
        ("map:keys", "keys"),
        ("map:cells", "collide_a"),
        ("map:fa", "collide_a"),
        ("map:fb", "collide_b"),
        ("unmap:fa", "integrate"),
        ("unmap:fb", "integrate"),
        ("unmap:keys", "integrate"),
    ]
    # 300 us a map command; no map dispatch recorded: each costs the median kernel
    # dispatch, 100 us; sync tasks go first, by longest path: dispatched unmap:cells 0-100,
    # map:keys 100-200, map:fb 200-300, map:fa 300-400, grid 400-500, map:cells 500-600; on
    # the device 100-400, 400-700, 700-1000, 1000-1300, grid 1300-3300, map:cells 3300-3600.
    # keys 730-3230 (after the wait on map:keys), collide_b 3330-4830 (grid), collide_a
    # 3630-4630 (map:cells); unmap:keys dispatched 3600-3700, run 3700-4000; unmap:fa
    # 4650-4750 (woken 20 after collide_a), run 4750-5050; unmap:fb 4850-4950, run
    # 5050-5350; integrate dispatched 4950-5050, its kernel 5350-5850.
    ms, tl = predicted_ms(synthetic_recording(), Machine(name="maps", map_us=300.0), mode="mapped")
    assert ms == pytest.approx(5.85, abs=NS)
    maps = [e for e in tl.events if e.kind == "map" and e.step == 2]
    assert len(maps) == 8 and {e.duration_ns for e in maps} == {300_000}
    assert tl.run.to_dict()["inserted"] == [
        [s.name, s.kind, s.handle, s.before] for s in plan.inserted
    ]


def test_shared_mode_replays_the_recordings_zero_copy_and_reads_older_names():
    # the synthetic recording used SVM: shared, the best zero-copy memory, inserts nothing
    _, svm = predicted_ms(synthetic_recording(), Machine(name="zc"), mode="shared")
    assert svm.run.memory == "svm" and svm.run.inserted == ()
    assert svm.run.mode == "shared"
    # an older timeline recorded the mapped policy as "shared": replayed, it maps
    old = synthetic_recording()
    old.run = dataclasses.replace(old.run, memory="shared")
    _, mapped = predicted_ms(old, Machine(name="zc", map_us=300.0))
    assert mapped.run.memory == "mapped" and mapped.run.inserted
    assert (mapped.run.replay or {})["recorded_mode"] == "mapped"


def test_a_machine_without_zero_copy_refuses_shared_mode():
    with pytest.raises(MachineError, match="'pcie2-x16' has no zero-copy"):
        replay_timeline(synthetic_recording(), "pcie2-x16", mode="svm")


def test_variability_steps_replays_whole_recorded_steps():
    # keys on the critical path in some steps: a step lasts max(3630, K) + 620 us
    keys = (9000, 2500, 3000, 4000, 5000, 4400)  # step 0 is the warm-up, left out
    rec = synthetic_recording(keys)
    recorded = step_ms(rec)[1:]
    assert recorded == pytest.approx([4.25, 4.25, 4.62, 5.62, 5.02], rel=1e-12)
    # median: every task at its median (keys 4000 us)
    median = replay_timeline(rec, Machine(), steps=5, variability="median")
    assert step_ms(median) == pytest.approx([4.62] * 5, abs=NS)
    # steps: each replayed step is one recorded step, drawn reproducibly from the seed
    drawn = step_ms(replay_timeline(rec, Machine(), steps=40, seed=3))
    assert all(any(abs(d - r) < 1e-9 for r in recorded) for d in drawn), drawn
    assert len({round(d, 6) for d in drawn}) == 4  # every distinct recorded step comes up
    assert drawn == step_ms(replay_timeline(rec, Machine(), steps=40, seed=3))
    assert drawn != step_ms(replay_timeline(rec, Machine(), steps=40, seed=4))


# -- a recording on one shared host core -----------------------------------------------------
SHARED_GRAPH = {
    "name": "one-core",
    "tasks": [
        {"name": "k", "affinity": "gpu", "reads": [], "writes": ["x"], "after": []},
        {"name": "c1", "affinity": "cpu", "reads": ["x"], "writes": ["y"], "after": []},
        {"name": "c2", "affinity": "cpu", "reads": ["x"], "writes": ["z"], "after": []},
        {"name": "k2", "affinity": "gpu", "reads": ["y", "z"], "writes": ["w"], "after": []},
    ],
    "handles": {h: [8_000, 1000] for h in "xyzw"},
}
SHARED_LANES = ["gpu-control", "cpu-worker-0", "cpu-worker-1", "opencl-queue"]


def one_core_step(step, t0, _):
    """Recorded with 2 workers on 1 host core, a device that runs on that core: c1 (600
    us of work) and c2 (1000) run together at half speed from 1100: c1 ends at 2300, c2
    at 2700 (its last 400 alone)."""

    def ev(lane, task, kind, a, b, detail=""):
        return Event(step, lane, task, kind, t0 + a * US, t0 + b * US, detail)

    return [
        ev(0, "k", "dispatch", 0, 100),
        ev(0, "k", "wait", 100, 1100, "k"),
        ev(0, "k2", "idle", 1100, 2700, "c2"),
        ev(0, "k2", "dispatch", 2700, 2800),
        ev(0, "k2", "wait", 2800, 3300, "k2"),
        ev(3, "k", "gpu_kernel", 100, 1100),
        ev(3, "k2", "gpu_kernel", 2800, 3300),
        ev(1, "c1", "idle", 0, 1100, "k"),
        ev(1, "c1", "cpu", 1100, 2300),
        ev(1, "", "idle", 2300, 3300, "step end"),
        ev(2, "c2", "idle", 0, 1100, "k"),
        ev(2, "c2", "cpu", 1100, 2700),
        ev(2, "", "idle", 2700, 3300, "step end"),
    ], t0 + 3300 * US


def test_the_fit_divides_out_the_recorded_sharing_of_the_cores():
    rec = synthetic_recording((0,) * 5, SHARED_GRAPH, SHARED_LANES, one_core_step)
    costs = fit_costs(rec, host_cores=1, device_host_threads=1)
    assert costs.tasks["c1"].median_us == pytest.approx(600, abs=1e-9)
    assert costs.tasks["c2"].median_us == pytest.approx(1000, abs=1e-9)
    one_core = Machine(name="1 core", host_cores=1, device_host_threads=1)
    two_cores = Machine(name="2 cores", host_cores=2, device_host_threads=1)
    # on its own machine the sharing comes back: the recorded 3.3 ms
    assert predicted_ms(rec, one_core, costs=costs)[0] == pytest.approx(3.3, abs=NS)
    # with a core each: c1 1100-1700, c2 1100-2100, k2 dispatched 2100-2200, run to 2700
    assert predicted_ms(rec, two_cores, costs=costs)[0] == pytest.approx(2.7, abs=NS)
    # a recording from a device that is not PoCL's is fitted as if every thread had had a
    # core: c2 keeps its 1600 us span, and the two cores do not help
    assert fit_timeline(rec).tasks["c2"].median_us == pytest.approx(1600, abs=1e-9)
    assert predicted_ms(rec, two_cores)[0] == pytest.approx(3.3, abs=NS)


# -- a recording made here: what does not depend on timing -----------------------------------
STEPS = 12


@pytest.fixture(scope="module")
def recordings():
    """Shared and copy memory on 3 workers, a few steps of the replay benchmark's scene."""
    scene = replay_scene()
    runs = {
        mode: run_scene(scene, STEPS, cpu_workers=3, mode=mode, progress=False).timeline
        for mode in ("shared", "copy")
    }
    return scene, runs


def test_a_shared_run_replayed_as_copy_mode_inserts_the_copies(recordings):
    _, runs = recordings
    tl = replay_timeline(runs["shared"], "this-machine", mode="copy")
    assert tl.run.memory == "copy" and tl.run.predicted
    # a shared run has no copies to fit a link from: the development machine's is taken
    assert str(THIS_MACHINE_LINK.bandwidth_gb_s) in tl.run.replay["link_source"]
    assert [t.kind for t in tl.run.inserted].count("d2h") >= 4
    assert tl.run.inserted == runs["copy"].run.inserted
    assert len(tl.steps) == STEPS and all(e > s for _, s, e in tl.steps)


def test_another_worker_count_rebuilds_the_simulations_graph(recordings):
    scene, runs = recordings
    tl = replay_timeline(runs["shared"], "this-machine", cpu_workers=1, scene=scene)
    assert tl.run.replay["graph_rebuilt_for_workers"] is True
    assert tl.lanes == ["gpu-control", "cpu-worker-0", "opencl-queue"]
    assert not any(t.startswith("merge") for t in tl.run.tasks)  # one group: no merge
    assert tl.run.replay["unmodelled"] == {}
    # back to 3 workers from the 1-worker timeline: the merge slices it lacks are
    # estimated from their bytes, none left to its cost hint
    back = replay_timeline(tl, "this-machine", cpu_workers=3, scene=scene, steps=3)
    assert sorted(back.run.replay["estimated_us"]) == ["merge[0]", "merge[1]", "merge[2]"]
    assert all(us > 0 for us in back.run.replay["estimated_us"].values())
    assert back.run.replay["unmodelled"] == {}


def test_a_gpu_shaped_recording_rebuilds_with_its_own_grid_build(monkeypatch):
    """A run whose device builds the grid with atomics (a GPU's "blocks" shape, forced
    here on PoCL) replays with another worker count: the recorded layout rebuilds its
    graph, and an older recording without one is read off its handles."""
    from sim_tasks.model import simulation

    monkeypatch.setattr(simulation.cl_kernels, "shape_for", lambda dev: "blocks")
    scene = replay_scene()
    recorded = run_scene(scene, 3, cpu_workers=2, mode="shared", progress=False).timeline
    assert recorded.run.grid_layout["shape"] == "blocks"
    tl = replay_timeline(recorded, "this-machine", cpu_workers=1, scene=scene, steps=2)
    assert tl.run.replay["graph_rebuilt_for_workers"] is True
    grid = next(t for t in tl.run.structure["tasks"] if t["name"] == "build_grid")
    assert "rank_in_cell" in grid["writes"] and "chunk_count" not in grid["writes"]
    older = Timeline.from_dict(json.loads(json.dumps(recorded.to_dict())))
    older.run = dataclasses.replace(older.run, grid_layout=None)
    replay_timeline(older, "this-machine", cpu_workers=1, scene=scene, steps=2)


def test_a_cost_model_for_another_graph_is_one_line_for_another_worker_count(recordings):
    scene, runs = recordings
    costs = fit_costs(runs["shared"])
    costs.tasks["collide_ls[7]"] = costs.tasks["collide_ls[0]"]  # a part this graph lacks
    with pytest.raises(
        InputFileError, match=r"cannot rebuild the costs for cpu_workers=1: .*ls\[7\]"
    ):
        replay_timeline(runs["shared"], "this-machine", cpu_workers=1, scene=scene, costs=costs)


def test_another_worker_count_needs_the_recorded_graph(recordings):
    scene, runs = recordings
    changed = Timeline.from_dict(json.loads(json.dumps(runs["shared"].to_dict())))
    changed.run.structure["tasks"][0]["reads"].append("rad_L")  # a graph this hetsim does not build
    with pytest.raises(InputFileError, match="record the run again"):
        replay_timeline(changed, "this-machine", cpu_workers=1, scene=scene)
    replay_timeline(changed, "this-machine", steps=3)  # the same worker count replays


def test_plans_rebuilt_from_a_timeline_match_the_recorded_plans(device, recordings):
    _, runs = recordings
    shared, copy = runs["shared"], runs["copy"]
    assert shared.run.memory == ("svm" if device.fine_grain_svm else "mapped")
    for recorded, target in ((shared, copy), (copy, shared), (shared, shared)):
        plan = plan_replay(recorded.run.structure, target.run.memory)
        inserted = [InsertedTask(s.name, s.kind, s.handle, s.before) for s in plan.inserted]
        assert tuple(inserted) == target.run.inserted
        assert plan.graph.names == list(target.run.tasks)
        edges = sorted(target.run.edges or ())
        assert sorted(plan.graph.scheduling_dag().edges()) == edges


def test_a_mapped_plan_rebuilt_from_a_timeline_matches_the_policys(recordings):
    scene, runs = recordings
    sim = Simulation(scene, 3, mode="mapped")
    planned = sim.data.policy.plan(sim.graph, sim.data)
    rebuilt = plan_replay(runs["copy"].run.structure, "mapped")
    assert planned.inserted and rebuilt.inserted == planned.inserted
    assert rebuilt.graph.names == planned.graph.names


def test_presets_load_and_bad_names_and_files_are_named(tmp_path):
    names = preset_names()
    for name in ("this-machine", "apu", "pcie2-x16", "pcie4-x16"):
        assert name in names
    for name in names:
        m = load_machine(name)
        assert isinstance(m, Machine) and m.name == name and m.source
    assert load_machine("this-machine").host_cores == os.cpu_count()
    assert not load_machine("pcie2-x16").zero_copy
    assert (
        load_machine("pcie2-x16").link.bandwidth_gb_s
        < load_machine("pcie4-x16").link.bandwidth_gb_s
    )
    with pytest.raises(MachineError, match="no machine 'h100'.*apu"):
        load_machine("h100")
    bad = tmp_path / "bad.toml"
    bad.write_text("cpu_workers = 'three'\n")
    with pytest.raises(MachineError, match="cpu_workers must be a positive integer"):
        load_machine(bad)
    for mode in ("shared", "svm"):
        with pytest.raises(MachineError, match="zero-copy"):
            replay_timeline(
                Timeline(lanes=[], run=RunDescription(memory=mode, structure={})),
                "pcie2-x16",
                mode=mode,
            )
    with pytest.raises(InputFileError, match="no graph structure"):
        replay_timeline(Timeline(lanes=["gpu-control"]), "apu")


def test_hetsim_replay_writes_its_files(recordings, tmp_path):
    _, runs = recordings
    path = runs["shared"].save(tmp_path / "run" / "timeline.json")
    parser = argparse.ArgumentParser()
    add_replay_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "replay"
    args = parser.parse_args(["replay", str(path), "--machine", "pcie2-x16", "--out", str(out)])
    assert cmd_replay(args) == 0
    for name in ("timeline.json", "trace.json", "report.html", "summary.json"):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["predicted"]["memory"] == "copy"  # no zero-copy over PCIe
    assert summary["predicted"]["step_ms"]["median"] > 0
    assert summary["machine"]["name"] == "pcie2-x16"
    predicted = Timeline.load(out / "timeline.json")
    assert predicted.run.predicted is True
    # a curve fitted on this machine's cores says nothing of pcie2-x16's four beside a GPU
    assert predicted.run.replay["cpu_slowdown"].startswith("processor sharing")
    assert "PREDICTED" in (out / "report.html").read_text()
    args = parser.parse_args(["replay", str(path), "--machine", "nowhere", "--out", str(out)])
    with pytest.raises(MachineError, match="no machine 'nowhere'"):
        cmd_replay(args)


def test_figure4_predictions_add_panels_beside_the_measured_ones(recordings, tmp_path):
    _, runs = recordings
    panels = predicted_panels(runs, "apu")
    assert [label for label, _ in panels] == [
        "(c) shared memory, predicted on apu",
        "(d) copy memory, predicted on apu",
    ]
    assert [tl.run.memory for _, tl in predicted_panels(runs, "pcie4-x16")] == ["copy"]
    for mode, tl in runs.items():
        tl.save(tmp_path / mode / "timeline.json")
    (tmp_path / "summary.json").write_text(json.dumps({"scene": "small-paper"}))
    entry = figure4_predictions(tmp_path, ["apu", "pcie4-x16"])
    assert set(entry) == {"apu", "pcie4-x16"} and set(entry["apu"]) == {"shared", "copy"}
    assert "PREDICTED" in (tmp_path / "figure4.html").read_text()
    assert json.loads((tmp_path / "summary.json").read_text())["predicted"] == entry
    assert (tmp_path / "predicted" / "pcie4-x16-copy" / "trace.json").exists()
