import json

import pytest

from profiles import Event, Timeline, check_nesting, chrome_trace, save_chrome_trace
from profiles.run import RunDescription
from profiles.trace import DEVICE_PID, PID, merged_chrome_trace

pytestmark = pytest.mark.timeout(120)

MS = 1_000_000
ORIGIN_NS = 5 * 10**12
LANES = ["gpu-control", "cpu-worker-0", "opencl-queue"]


def run_with_overlapping_device_spans(extra=()) -> Timeline:
    """Two 10 ms steps; on the queue lane a copy starts before the kernel ends (the two
    overlap without nesting), and a map follows."""
    spans = []
    for step in (0, 1):
        t0 = ORIGIN_NS + step * 10 * MS
        rows = [
            (0, "k", "dispatch", 0, 1, ""),
            (0, "k", "wait", 1, 6, ""),
            (0, "r", "copy", 6, 6.5, "host copy"),
            (1, "c", "idle", 0, 2, ""),
            (1, "c", "cpu", 2, 8, ""),
            (2, "k", "gpu_kernel", 1, 5, "smooth"),
            (2, "k", "copy", 4.5, 6, "read back"),
            (2, "k", "map", 6, 6.2, "map"),
            *extra,
        ]
        for lane, task, kind, start, end, detail in rows:
            spans.append(
                Event(step, lane, task, kind, t0 + int(start * MS), t0 + int(end * MS), detail)
            )
    spans.sort(key=lambda e: (e.start_ns, e.lane))
    return Timeline(
        lanes=LANES,
        events=spans,
        steps=[(0, ORIGIN_NS, ORIGIN_NS + 10 * MS), (1, ORIGIN_NS + 10 * MS, ORIGIN_NS + 20 * MS)],
        graph="g",
        executor="threaded",
        run=RunDescription(scene="paper", mode="copy"),
    )


def thread_names(trace) -> dict[int, str]:
    return {e["tid"]: e["args"]["name"] for e in trace["traceEvents"] if e["name"] == "thread_name"}


def process_names(trace) -> dict[int, str]:
    return {
        e["pid"]: e["args"]["name"] for e in trace["traceEvents"] if e["name"] == "process_name"
    }


def spans(trace):
    return [e for e in trace["traceEvents"] if e["ph"] == "X"]


def test_trace_format_and_units():
    trace = chrome_trace(run_with_overlapping_device_spans())
    assert trace["displayTimeUnit"] == "ms"
    # the host's threads in one process, the device's tracks in another
    assert process_names(trace) == {PID: "paper / copy", DEVICE_PID: "OpenCL device"}
    assert {e["pid"] for e in trace["traceEvents"]} == {PID, DEVICE_PID}
    device = {thread_names(trace)[e["tid"]] for e in spans(trace) if e["pid"] == DEVICE_PID}
    assert device == {"opencl-queue", "opencl-copies", "opencl-maps"}
    dispatch = [e for e in spans(trace) if e["cat"] == "dispatch"]
    assert [(e["ts"], e["dur"]) for e in dispatch] == [(0.0, 1000.0), (10000.0, 1000.0)]
    assert dispatch[1]["args"] == {"step": 1, "task": "k", "detail": ""}
    assert all(isinstance(e["ts"], float) and isinstance(e["dur"], float) for e in spans(trace))
    assert {e["cat"] for e in spans(trace)} >= {"wait", "cpu", "gpu_kernel", "copy"}
    assert "idle" not in {e["cat"] for e in spans(trace)}  # idle is the gap between slices
    with_idle = chrome_trace(run_with_overlapping_device_spans(), idle=True)
    assert "idle" in {e["cat"] for e in spans(with_idle)}
    assert check_nesting(with_idle) == []
    # a device command is named by its kernel's label, its task in args
    kernels = [e for e in spans(trace) if e["cat"] == "gpu_kernel"]
    assert {(e["name"], e["args"]["task"]) for e in kernels} == {("smooth", "k")}
    steps = [e for e in spans(trace) if e["cat"] == "step"]
    assert [e["name"] for e in steps] == ["step 0", "step 1"]


def test_device_kinds_get_their_own_tracks_so_spans_nest():
    trace = chrome_trace(run_with_overlapping_device_spans())
    assert check_nesting(trace) == []
    names = thread_names(trace)
    by_track = {}
    for e in spans(trace):
        by_track.setdefault(names[e["tid"]], set()).add(e["cat"])
    assert by_track["opencl-queue"] == {"gpu_kernel"}
    assert by_track["opencl-copies"] == {"copy"}
    assert by_track["opencl-maps"] == {"map"}
    assert by_track["gpu-control"] == {"dispatch", "wait", "copy"}  # the host's copy stays
    # every lane is a named thread, in display order
    order = {
        e["tid"]: e["args"]["sort_index"]
        for e in trace["traceEvents"]
        if e["name"] == "thread_sort_index"
    }
    ranked = [names[t] for t in sorted(order, key=order.get)]
    assert ranked == [
        "steps",
        "gpu-control",
        "cpu-worker-0",
        "opencl-queue",
        "opencl-copies",
        "opencl-maps",
    ]


def test_spans_that_still_overlap_go_to_an_overflow_track():
    # a second kernel overlapping the first without nesting (a predicted timeline might)
    trace = chrome_trace(run_with_overlapping_device_spans([(2, "k2", "gpu_kernel", 3, 7, "")]))
    assert check_nesting(trace) == []
    names = thread_names(trace)
    kernels = {names[e["tid"]] for e in spans(trace) if e["name"] == "k2"}
    assert kernels == {"opencl-queue #2"}


def test_check_nesting_reports_partial_overlap_and_unnamed_threads():
    trace = chrome_trace(run_with_overlapping_device_spans())
    queue = next(t for t, n in thread_names(trace).items() if n == "opencl-queue")
    broken = json.loads(json.dumps(trace))
    copy = next(
        e for e in spans(broken) if e["args"].get("detail") == "read back" and e["ts"] < 10000
    )
    copy["tid"] = queue
    problems = check_nesting(broken)
    assert len(problems) == 1 and "without nesting" in problems[0]
    broken["traceEvents"].append(
        {"ph": "X", "name": "stray", "pid": 1, "tid": 99, "ts": 0.0, "dur": 1.0}
    )
    broken["traceEvents"].append(
        {"ph": "X", "name": "bad", "pid": 1, "tid": queue, "ts": 0.0, "dur": -1.0}
    )
    problems = check_nesting(broken)
    assert any("tid 99 has spans but no thread_name" in p for p in problems)
    assert any("'bad'" in p for p in problems)
    # spans that merely touch, or nest exactly, are fine
    touching = [
        {"ph": "M", "name": "thread_name", "pid": 1, "tid": 0, "args": {"name": "t"}},
        {"ph": "X", "name": "a", "pid": 1, "tid": 0, "ts": 0.0, "dur": 0.1 + 0.2},
        {"ph": "X", "name": "b", "pid": 1, "tid": 0, "ts": 0.3, "dur": 1.0},
        {"ph": "X", "name": "c", "pid": 1, "tid": 0, "ts": 0.3, "dur": 1.0},
    ]
    assert check_nesting(touching) == []


def test_save_chrome_trace_writes_json(tmp_path):
    tl = run_with_overlapping_device_spans()
    path = save_chrome_trace(tl, tmp_path / "out" / "trace.json")
    back = json.loads(path.read_text())
    assert back == json.loads(json.dumps(chrome_trace(tl)))
    assert check_nesting(back) == []


def test_empty_and_predicted_timelines():
    trace = chrome_trace(
        Timeline(
            lanes=["serial", "opencl-queue"], run=RunDescription(predicted=True), graph="step:paper"
        )
    )
    assert check_nesting(trace) == []
    assert set(thread_names(trace).values()) == {"steps", "serial", "opencl-queue"}
    process = next(e for e in trace["traceEvents"] if e["name"] == "process_name")
    assert process["args"]["name"] == "step:paper (predicted)"


def test_a_trimmed_timeline_says_which_steps_it_kept():
    from profiles import Recorder
    from taskgraph import RunInfo, SpanKind

    rec = Recorder(keep_first=1, keep_last=2)
    rec.on_run_start(RunInfo("g", ("serial",), "serial"))
    for s in range(6):
        rec.on_span(0, s, "t", SpanKind.CPU, 100 * s, 100 * s + 50)
        rec.on_step_end(s, 100 * s, 100 * s + 90)
    trace = chrome_trace(rec.timeline())
    assert trace["otherData"]["steps_kept"] == "0, 4-5"
    assert trace["otherData"]["run_steps"] == 6
    steps = [e["name"] for e in trace["traceEvents"] if e.get("cat") == "step"]
    assert steps == ["step 0", "step 4", "step 5"]
    assert check_nesting(trace) == []


def test_flow_events_link_tasks_that_enabled_each_other_on_other_threads():
    from test_stats import diamond

    tl = diamond()  # a(gpu) -> b, c (cpu) -> d(gpu), three steps
    trace = chrome_trace(tl, idle=True)
    assert check_nesting(trace) == []
    events = trace["traceEvents"]
    starts = {e["id"]: e for e in events if e["ph"] == "s"}
    finishes = {e["id"]: e for e in events if e["ph"] == "f"}
    assert starts.keys() == finishes.keys() and len(starts) == 4 * 3  # every edge, every step
    names = thread_names_of(trace)

    def slice_at(point):
        """The task of the slice the flow point binds to (it lies inside it)."""
        (task,) = {
            e["args"]["task"]
            for e in spans(trace)
            if (e["pid"], e["tid"]) == (point["pid"], point["tid"])
            and e["ts"] <= point["ts"] <= e["ts"] + e["dur"]
            and e["cat"] != "step"
        }
        return task

    linked = set()
    for i, s in starts.items():
        f = finishes[i]
        assert f["bp"] == "e" and s["cat"] == f["cat"] and s["name"] == f["name"]
        u, v = slice_at(s), slice_at(f)
        assert (u, v) in tl.run.edges and s["name"] == f"{u} -> {v}"
        assert names[(s["pid"], s["tid"])] != names[(f["pid"], f["tid"])]
        linked.add((u, v))
    assert linked == {("a", "b"), ("a", "c"), ("b", "d"), ("c", "d")}
    # a's flows leave its device command; d's arrive at its dispatch on the control thread
    a_out = [s for s in starts.values() if s["name"].startswith("a ->")]
    assert {s["pid"] for s in a_out} == {DEVICE_PID}


def thread_names_of(trace) -> dict[tuple[int, int], str]:
    return {
        (e["pid"], e["tid"]): e["args"]["name"]
        for e in trace["traceEvents"]
        if e["name"] == "thread_name"
    }


def test_counters_for_busy_workers_and_queue_depth():
    from test_stats import diamond

    trace = chrome_trace(diamond())
    counters = [e for e in trace["traceEvents"] if e["ph"] == "C"]
    busy = [e["args"]["busy workers"] for e in counters if e["name"] == "busy workers"]
    depth = [e["args"]["queue depth"] for e in counters if e["name"] == "queue depth"]
    assert max(busy) == 2 and busy[-1] == 0 and min(busy) == 0
    assert {e["pid"] for e in counters if e["name"] == "queue depth"} == {DEVICE_PID}
    # d's kernel and copy overlap: two commands in the queue at once, none at the end
    assert max(depth) == 2 and depth[-1] == 0


def test_wake_up_latency_is_a_slice_of_its_own():
    from test_stats import late_wake_timeline

    trace = chrome_trace(late_wake_timeline())
    assert check_nesting(trace) == []
    late = sorted(
        (thread_names(trace)[e["tid"]], round(e["dur"], 3))
        for e in spans(trace)
        if e["cat"] == "wake-up"
    )
    us = 1000.0
    assert late == [
        ("cpu-worker-0", 0.2 * us),
        ("cpu-worker-1", 0.5 * us),
        ("gpu-control", 0.1 * us),
        ("gpu-control", 0.3 * us),  # inside the wait span on g
    ]


def test_a_merged_trace_gives_each_run_its_processes_and_a_shared_time_zero():
    one = run_with_overlapping_device_spans()
    later = Timeline(
        lanes=one.lanes,
        events=[
            Event(e.step, e.lane, e.task, e.kind, e.start_ns + 7 * MS, e.end_ns + 7 * MS, e.detail)
            for e in one.events
        ],
        steps=[(s, a + 7 * MS, b + 7 * MS) for s, a, b in one.steps],
        run=RunDescription.from_meta({"scene": "paper", "mode": "shared"}),
    )
    merged = merged_chrome_trace({"copy": one, "shared": later})
    assert check_nesting(merged) == []
    names = process_names(merged)
    assert sorted(names.values()) == [
        "copy: OpenCL device",
        "copy: paper / copy",
        "shared: OpenCL device",
        "shared: paper / shared",
    ]
    first_step = {
        names[e["pid"]].split(":")[0]: e["ts"] for e in spans(merged) if e["name"] == "step 0"
    }
    assert first_step == {"copy": 0.0, "shared": 0.0}  # each run's time zero: its first step
    own = chrome_trace(later)
    assert sorted(e["ts"] for e in spans(merged) if names[e["pid"]].startswith("shared")) == sorted(
        e["ts"] for e in spans(own)
    )
    assert set(merged["otherData"]["runs"]) == {"copy", "shared"}
