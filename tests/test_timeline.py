import json
from pathlib import Path

import pytest

from profiles import Event, Particles, RunDescription, Timeline
from profiles.timeline import VERSION

DATA = Path(__file__).parent / "data"


def sample():
    return Timeline(
        lanes=["gpu-control", "cpu-worker-0", "opencl-queue"],
        events=[
            Event(0, 0, "k", "dispatch", 10**15 + 1, 10**15 + 7),
            Event(0, 2, "k", "gpu_kernel", 10**15 + 9, 10**15 + 99, "x"),
            Event(0, 1, "c", "cpu", 10**15 + 3, 10**15 + 50),
        ],
        steps=[(0, 10**15, 10**15 + 100)],
        graph="g",
        executor="threaded",
        run=RunDescription(
            device="d", cpu_workers=1, edges=(("k", "c"),), extra={"nested": {"a": [1, 2]}}
        ),
        clock={"drift_ns": 3, "residual_ns": 2},
        error="TaskFailed: boom",
    )


def test_json_round_trip_is_lossless(tmp_path):
    tl = sample()
    path = tl.save(tmp_path / "t" / "timeline.json")
    back = Timeline.load(path)
    assert back == tl
    assert back.events[0].start_ns == 10**15 + 1  # ns integers survive exactly


def test_load_rejects_other_files(tmp_path):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="not a hetsim timeline"):
        Timeline.load(p)
    p.write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        Timeline.load(p)


def test_bad_lane_index_is_named():
    d = sample().to_dict()
    d["events"][1][1] = 9
    with pytest.raises(ValueError, match="event 1 names lane 9"):
        Timeline.from_dict(d)


def test_step_durations():
    assert sample().step_durations_ms() == [pytest.approx(100e-6)]


def test_unknown_versions_are_refused(tmp_path):
    d = sample().to_dict()
    d["version"] = 7
    p = tmp_path / "new.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="timeline version 7 is not one of"):
        Timeline.load(p)


def test_the_run_description_is_written_once_under_run():
    d = sample().to_dict()
    assert d["version"] == VERSION == 3 and "meta" not in d
    assert d["run"]["device"] == "d" and d["run"]["edges"] == [["k", "c"]]
    assert d["clock"] == {"drift_ns": 3, "residual_ns": 2} and d["error"] == "TaskFailed: boom"


# Real files of the older versions (tests/data/README.md says how each was made): a pile
# run of 4 steps in shared memory with one worker on PoCL.
@pytest.mark.parametrize("name", ["timeline-v1.json", "timeline-v2.json", "events-v1.jsonl"])
def test_older_files_load_into_the_typed_description(name, tmp_path):
    tl = Timeline.load(DATA / name)
    run = tl.run
    assert run.scene == "pile" and run.mode == "shared" and run.cpu_workers == 1
    assert run.particles == Particles(120, 4) and run.precision == "float32"
    assert run.dt_s is not None and run.dt_s > 0
    assert run.memory in ("svm", "mapped") and run.device
    assert set(run.lane_roles.values()) == {"control", "worker", "queue"}
    assert run.tasks and run.edges and run.structure and run.structure["handles"]
    assert run.extra == {} and tl.error is None  # every fact has its field
    assert len(tl.steps) == 4 and tl.events
    # written again as the current version, it reads back the same
    again = Timeline.load(tl.save(tmp_path / "again.json"))
    assert again == tl


def test_version_2_kept_the_clock_drift_in_meta():
    tl = Timeline.load(DATA / "timeline-v2.json")
    assert tl.clock is not None and set(tl.clock) >= {"start", "end", "drift_ns", "residual_ns"}
    assert tl.run.clock == tl.clock["start"]  # the start calibration is the run's
    assert Timeline.load(DATA / "timeline-v1.json").aggregates is None
    assert Timeline.load(DATA / "timeline-v2.json").aggregates["steps"] == 4


def test_kept_steps_as_ranges_and_a_window_of_steps(tmp_path):
    tl = Timeline(lanes=["a"], steps=[(s, 10 * s, 10 * s + 5) for s in (0, 1, 2, 5, 7, 8)])
    assert tl.kept_steps_text() == "0-2, 5, 7-8"
    assert Timeline(lanes=["a"]).kept_steps_text() == "none"
    tl.aggregates = {"steps": 9}
    assert tl.trimmed
    tl.events = [Event(s, 0, "t", "cpu", 10 * s, 10 * s + 1) for s in (0, 1, 2, 5, 7, 8)]
    path = tl.save(tmp_path / "t.json")
    window = Timeline.load(path, steps=(2, 7))
    assert [s for s, _, _ in window.steps] == [2, 5, 7]
    assert [e.step for e in window.events] == [2, 5, 7]
    assert window.aggregates == {"steps": 9}


def test_stream_files_are_told_from_timelines_and_bad_lines_named(tmp_path):
    from profiles.timeline import stream_header

    p = tmp_path / "s.jsonl"
    p.write_text(stream_header(["a", "b"], "g", "serial", {"m": 1}) + '[0,5,"t","cpu",1,2,""]\n')
    with pytest.raises(ValueError, match="line 2 names lane 5 of 2"):
        Timeline.load(p)
    p.write_text(stream_header(["a"], "g", "serial", {}) + '{"what": 1}\n')
    with pytest.raises(ValueError, match="line 2 is not an event stream line"):
        Timeline.load(p)
