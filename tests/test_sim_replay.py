"""Replaying recorded simulation runs: validation against measured runs on this machine,
the memory plans rebuilt from a timeline, the presets and the ``hetsim replay`` pieces."""

import argparse
import json
import math
import os
import time

import numpy as np
import pytest

from profiles import Timeline, step_summary
from sim_tasks.replay import (
    THIS_MACHINE_LINK,
    add_replay_parser,
    cmd_replay,
    figure4_predictions,
    load_machine,
    predicted_panels,
    preset_names,
    replay_timeline,
)
from sim_tasks.runner import run_scene
from sim_tasks.scene import SceneError, scene_from_dict
from sim_tasks.simulation import Simulation
from taskgraph import Machine, plan_replay

pytestmark = pytest.mark.timeout(300)

STEPS = 150
TOLERANCE = 0.15


def small_paper_scene(n_small=20_000, n_large=200):
    """The paper scene scaled down to two fifths: the same disc sizes, packing, material
    and sort in a box of two fifths of the area (about 2 ms a step here, against 3-5 ms).
    On much smaller scenes the step is mostly the scheduler's own overhead and the
    prediction's error reaches 15-30 % (docs/replay.md)."""
    f = math.sqrt(n_small / 50_000)
    return scene_from_dict(
        {
            "name": "small-paper",
            "gravity": [0.0, -9.81],
            "box": {"width": 0.8 * f, "height": 0.7 * f},
            "material": {"stiffness": 1000.0, "restitution": 0.5, "density": 1.0},
            "small": {
                "radius": 0.001,
                "count": n_small,
                "layout": "lattice",
                "packing": 0.5,
                "jitter": 0.1,
                "seed": 2,
            },
            "large": {
                "count": n_large,
                "radius_min": 0.004,
                "radius_max": 0.012,
                "fill_height": 0.85,
                "seed": 1,
            },
            "sort": {"enabled": True, "phases_per_step": 2, "block": 512},
        }
    )


def _busy_s() -> float:
    """Busy core-seconds of the whole machine so far (Linux; 0 elsewhere)."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return 0.0
    return (sum(v) - v[3] - v[4]) / os.sysconf("SC_CLK_TCK")


def record(scene, mode, workers):
    """A recorded run and the other processes' load during it (busy cores)."""
    t, busy, own = time.time(), _busy_s(), sum(os.times()[:2])
    result = run_scene(scene, STEPS, cpu_workers=workers, mode=mode, progress=False)
    wall = time.time() - t
    foreign = max(0.0, (_busy_s() - busy) - (sum(os.times()[:2]) - own)) / wall
    return result.timeline, foreign


def median_step_ms(tl: Timeline) -> float:
    return step_summary(tl, skip_steps=1)["step_ms"]["median"]


#: Rounds of recordings: at least MIN_ROUNDS, more (up to MAX_ROUNDS) while the runs of
#: one kind disagree by more than SPREAD (max over min of their median steps, less 1):
#: the 2-core machine's speed drifts with what else runs on it.
MIN_ROUNDS, MAX_ROUNDS, SPREAD = 3, 6, 0.2
#: Busy cores of other processes (during a recording) above which a failed timing check
#: says the machine was too busy to check rather than fail.
BUSY = 0.5
KINDS = (("shared3", "shared", 3), ("copy3", "copy", 3), ("shared1", "shared", 1))


class Recordings:
    """Rounds of: shared mode on 3 workers (the recording to replay), and the runs to
    predict, copy mode on 3 workers and shared mode on 1, interleaved so that a change in
    the machine's speed hits all three alike."""

    def __init__(self, scene):
        self.scene = scene
        self.runs: dict[str, list[Timeline]] = {key: [] for key, _, _ in KINDS}
        self.loads: list[float] = []
        for _ in range(MIN_ROUNDS):
            self.add_round()

    def add_round(self) -> None:
        for key, mode, workers in KINDS:
            tl, load = record(self.scene, mode, workers)
            self.runs[key].append(tl)
            self.loads.append(load)

    def spread(self, key: str) -> float:
        medians = [median_step_ms(tl) for tl in self.runs[key]]
        return max(medians) / min(medians) - 1

    def settle(self, *keys: str) -> None:
        while len(self.runs["shared3"]) < MAX_ROUNDS and max(map(self.spread, keys)) > SPREAD:
            self.add_round()


@pytest.fixture(scope="module")
def recordings():
    return Recordings(small_paper_scene())


def check_prediction(recordings, target, attempts=2, **replay_args):
    """The median over rounds of (prediction from the round's shared run) / (the round's
    measured run): pairing runs recorded seconds apart cancels the machine's drift. A
    miss on the first attempt records fresh rounds and judges those alone (the 2-core
    machine's speed can change between rounds by more than the tolerance)."""
    recordings.settle("shared3", target)
    first = 0
    for attempt in range(attempts):
        runs = {key: tls[first:] for key, tls in recordings.runs.items()}
        predicted = [
            median_step_ms(replay_timeline(tl, "this-machine", **replay_args))
            for tl in runs["shared3"]
        ]
        measured = [median_step_ms(tl) for tl in runs[target]]
        ratio = float(np.median(np.divide(predicted, measured)))
        if abs(ratio - 1) <= TOLERANCE:
            return ratio
        if attempt + 1 < attempts:
            first = len(recordings.runs["shared3"])
            for _ in range(MIN_ROUNDS):
                recordings.add_round()
    details = (
        f"predicted {target} / measured: {ratio:.3f}; predicted {np.round(predicted, 3)} ms "
        f"from each round's shared run, measured {np.round(measured, 3)} ms; other processes "
        f"kept up to {max(recordings.loads):.2f} cores busy during the recordings"
    )
    if max(recordings.loads) > BUSY:
        pytest.skip(f"the timing check needs a quiet machine: {details}")
    raise AssertionError(details)


def test_shared_run_replayed_as_copy_mode_predicts_the_copy_run(recordings):
    # The link: fitted on this machine (a shared run has no copies to fit it from).
    check_prediction(recordings, "copy3", mode="copy")
    tl = replay_timeline(recordings.runs["shared3"][0], "this-machine", mode="copy")
    assert tl.meta["memory"] == "copy" and tl.meta["predicted"]
    assert str(THIS_MACHINE_LINK.bandwidth_gb_s) in tl.meta["replay"]["link_source"]
    assert [row[1] for row in tl.meta["inserted"]].count("d2h") >= 4


def test_shared_run_replayed_on_one_worker_predicts_the_one_worker_run(recordings):
    scene = recordings.scene
    check_prediction(recordings, "shared1", cpu_workers=1, scene=scene)
    tl = replay_timeline(recordings.runs["shared3"][0], "this-machine", cpu_workers=1, scene=scene)
    assert tl.meta["replay"]["graph_rebuilt_for_workers"] is True
    assert tl.lanes == ["gpu-control", "cpu-worker-0", "opencl-queue"]
    assert not any(t.startswith("merge") for t in tl.meta["tasks"])  # one group: no merge
    assert tl.meta["replay"]["unmodelled"] == {}


def test_another_worker_count_needs_the_recorded_graph(recordings):
    tl = recordings.runs["shared3"][0]
    changed = Timeline.from_dict(json.loads(json.dumps(tl.to_dict())))
    changed.meta["graph"]["tasks"][0]["reads"].append("rad_L")  # a graph this hetsim does not build
    with pytest.raises(SceneError, match="record the run again"):
        replay_timeline(changed, "this-machine", cpu_workers=1, scene=recordings.scene)
    replay_timeline(changed, "this-machine", steps=3)  # the same worker count replays


def test_plans_rebuilt_from_a_timeline_match_the_recorded_plans(recordings):
    runs = recordings.runs
    shared, copy = runs["shared3"][0], runs["copy3"][0]
    assert shared.meta["memory"] == "svm"  # PoCL's CPU device has fine-grained SVM
    for recorded, target in ((shared, copy), (copy, shared), (shared, shared)):
        plan = plan_replay(recorded.meta["graph"], target.meta["memory"])
        assert [[s.name, s.kind, s.handle, s.before] for s in plan.inserted] == target.meta[
            "inserted"
        ]
        assert plan.graph.names == list(target.meta["tasks"])
        edges = sorted(map(tuple, target.meta["edges"]))
        assert sorted(plan.graph.scheduling_dag().edges()) == edges


def test_a_mapped_plan_rebuilt_from_a_timeline_matches_the_policys(recordings):
    sim = Simulation(recordings.scene, 3, mode="mapped")
    planned = sim.data.policy.plan(sim.graph, sim.data)
    rebuilt = plan_replay(recordings.runs["copy3"][0].meta["graph"], "shared")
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
    with pytest.raises(SceneError, match="no machine 'h100'.*apu"):
        load_machine("h100")
    bad = tmp_path / "bad.toml"
    bad.write_text("cpu_workers = 'three'\n")
    with pytest.raises(SceneError, match="'cpu_workers' must be a positive integer"):
        load_machine(bad)
    for mode in ("shared", "svm"):
        with pytest.raises(SceneError, match="zero-copy"):
            replay_timeline(
                Timeline(lanes=[], meta={"graph": {}, "tasks": {}, "memory": mode}),
                "pcie2-x16",
                mode=mode,
            )
    with pytest.raises(SceneError, match="meta\\['graph'\\]"):
        replay_timeline(Timeline(lanes=["gpu-control"]), "apu")


def test_hetsim_replay_writes_its_files(recordings, tmp_path):
    runs = recordings.runs
    path = runs["shared3"][0].save(tmp_path / "run" / "timeline.json")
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
    assert Timeline.load(out / "timeline.json").meta["predicted"] is True
    assert "PREDICTED" in (out / "report.html").read_text()
    args = parser.parse_args(["replay", str(path), "--machine", "nowhere", "--out", str(out)])
    with pytest.raises(SceneError, match="no machine 'nowhere'"):
        cmd_replay(args)


def test_figure4_predictions_add_panels_beside_the_measured_ones(recordings, tmp_path):
    runs = recordings.runs
    measured = {"shared": runs["shared3"][0], "copy": runs["copy3"][0]}
    panels = predicted_panels(measured, "apu")
    assert [label for label, _ in panels] == [
        "(c) shared memory, predicted on apu",
        "(d) copy memory, predicted on apu",
    ]
    assert [tl.meta["memory"] for _, tl in predicted_panels(measured, "pcie4-x16")] == ["copy"]
    for mode, tl in measured.items():
        tl.save(tmp_path / mode / "timeline.json")
    (tmp_path / "summary.json").write_text(json.dumps({"scene": "small-paper"}))
    entry = figure4_predictions(tmp_path, ["apu", "pcie4-x16"])
    assert set(entry) == {"apu", "pcie4-x16"} and set(entry["apu"]) == {"shared", "copy"}
    assert "PREDICTED" in (tmp_path / "figure4.html").read_text()
    assert json.loads((tmp_path / "summary.json").read_text())["predicted"] == entry
    assert (tmp_path / "predicted" / "pcie4-x16-copy" / "trace.json").exists()
