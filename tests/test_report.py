import re
import shutil
import subprocess
import sys

import pytest

from profiles import Event, Timeline, report_figure, write_report
from profiles.critical_path import complete_critical_path
from profiles.report import STYLES, class_styles, panel_rows, shown_step, span_classes
from profiles.run import RunDescription

pytestmark = pytest.mark.timeout(120)

MS = 1_000_000
THREADED_LANES = ["gpu-control", "cpu-worker-0", "cpu-worker-1", "opencl-queue"]
THREADED_ROWS = [*THREADED_LANES, "opencl-copies"]
SERIAL_ROWS = ["serial", "opencl-queue"]

# One step of the threaded run: (lane, task, kind, start_ms, end_ms, detail). Families
# first appear in the order sort, ls, merge: green, red, green.
THREADED_STEP = [
    (0, "build", "dispatch", 0, 1, ""),
    (0, "build", "wait", 1, 5, ""),
    (0, "collide", "idle", 5, 12, "merge"),
    (0, "collide", "dispatch", 12, 13, ""),
    (0, "collide", "wait", 13, 19, ""),
    (1, "sort[0]", "cpu", 0.5, 4, ""),
    (2, "sort[1]", "idle", 0, 1, ""),
    (2, "sort[1]", "cpu", 1, 4.5, ""),
    (1, "ls[0]", "idle", 4, 5.5, "build"),
    (1, "ls[0]", "cpu", 5.5, 9, ""),
    (2, "ls[1]", "idle", 4.5, 5.5, "build"),
    (2, "ls[1]", "cpu", 5.5, 10, ""),
    (1, "merge", "cpu", 10, 12, ""),
    (3, "build", "gpu_kernel", 1, 4, "grid"),
    (3, "build", "copy", 3.5, 5, "to host"),  # overlaps the kernel: its own row
    (3, "collide", "gpu_kernel", 13, 18, "collide"),
    (3, "collide", "copy", 18, 19, "to host"),
]
THREADED_EDGES = [
    ["build", "ls[0]"],
    ["build", "ls[1]"],
    ["sort[0]", "ls[0]"],
    ["sort[1]", "ls[1]"],
    ["ls[0]", "merge"],
    ["ls[1]", "merge"],
    ["merge", "collide"],
]
SERIAL_STEP = [
    (0, "build", "dispatch", 0, 1, ""),
    (1, "build", "gpu_kernel", 1, 3, "grid"),
    (0, "build", "wait", 1, 3, ""),
    (0, "sort", "cpu", 3, 8, ""),
    (0, "merge", "cpu", 8, 10, ""),
]


def build(lanes, durations_ms, step_spans, meta, origin_ns=7 * 10**12) -> Timeline:
    events, steps, t0 = [], [], origin_ns
    for k, duration in enumerate(durations_ms):
        steps.append((k, t0, t0 + int(duration * MS)))
        for lane, task, kind, start, end, detail in step_spans:
            events.append(
                Event(k, lane, task, kind, t0 + int(start * MS), t0 + int(end * MS), detail)
            )
        t0 += int(duration * MS)
    events.sort(key=lambda e: (e.start_ns, e.lane))
    return Timeline(
        lanes=lanes,
        events=events,
        steps=steps,
        graph="step:test",
        run=RunDescription.from_meta(meta),
    )


def threaded() -> Timeline:
    # step 0 is warm-up; of 20, 24, 22, 30 ms the (lower) median is step 3's 22 ms
    return build(
        THREADED_LANES,
        [50, 20, 24, 22, 30],
        THREADED_STEP,
        {"mode": "copy", "scene": "test", "edges": THREADED_EDGES, "cpu_workers": 2},
    )


def serial() -> Timeline:
    return build(
        ["serial", "opencl-queue"], [15, 18], SERIAL_STEP, {"mode": "shared", "predicted": True}
    )


def two_runs():
    return [("threaded, copy", threaded()), ("serial, predicted", serial())]


# -- the figure, without a browser -------------------------------------------------------
def test_rows_and_colour_classes():
    assert panel_rows(threaded()) == THREADED_ROWS
    assert panel_rows(serial()) == SERIAL_ROWS
    step = threaded().of_step(3)
    families = {e.task: cls for e, cls in zip(step, span_classes(step), strict=True)}
    assert families["sort[0]"] == families["sort[1]"] == "cpu:sort"
    assert families["ls[0]"] == families["ls[1]"] == "cpu:ls"
    assert families["merge"] == "cpu:merge"
    styles = class_styles([step])
    assert [styles[k].legend for k in ("cpu:sort", "cpu:ls", "cpu:merge")] == [
        "CPU: sort",
        "CPU: ls",
        "CPU: merge",
    ]
    assert len({styles[k].colour for k in ("cpu:sort", "cpu:ls", "cpu:merge")}) == 3


def test_figure_panels_rows_colours_and_fixed_extent():
    fig = report_figure(two_runs())
    layout = fig.layout
    assert layout.barmode == "overlay"
    assert list(layout.yaxis.ticktext) == THREADED_ROWS
    assert list(layout.yaxis2.ticktext) == SERIAL_ROWS
    # one time axis: same fixed extent (the longest shown step, 22 ms) in both panels
    assert tuple(layout.xaxis.range) == tuple(layout.xaxis2.range) == (0, 22.0)
    assert layout.xaxis2.title.text == "time in step (ms)"
    assert layout.xaxis.matches == "x2" or layout.xaxis2.matches == "x"
    titles = [a.text for a in layout.annotations]
    assert "step 3, 22.00 ms" in titles[0] and "PREDICTED" not in titles[0]
    assert "step 0, 15.00 ms" in titles[1] and "PREDICTED" in titles[1]

    styles = class_styles([threaded().of_step(3), serial().of_step(0)])
    colours = {s.legend: s.colour for s in styles.values()}
    spans = [t for t in fig.data if t.type == "bar" and t.meta != "critical-path"]
    bars = 0
    for trace in spans:
        assert trace.orientation == "h"
        assert trace.marker.color == colours[trace.name]
        bars += len(trace.x)
        assert all(0 <= b < 22.0 for b in trace.base)
        assert "customdata[4]" in trace.hovertemplate
    assert bars == len(threaded().of_step(3)) + len(serial().of_step(0))
    legend = [t.name for t in fig.data if t.showlegend is not False]
    assert len(legend) == len(set(legend)) == len({t.name for t in fig.data})

    def tasks(name, axis):
        return {c[0] for t in spans if t.name == name and t.yaxis == axis for c in t.customdata}

    assert tasks("CPU: sort", "y") == {"sort[0]", "sort[1]"}
    assert tasks("CPU: ls", "y") == {"ls[0]", "ls[1]"}
    assert tasks("CPU: sort", "y2") == {"sort"} and tasks("CPU: merge", "y2") == {"merge"}
    # the same family has the same colour in both panels; names written in the bars
    assert tasks("CPU: merge", "y") == {"merge"}
    assert "sort[0]" in next(t for t in spans if t.name == "CPU: sort").text
    copies = [t for t in spans if t.name == STYLES["copy"].legend and t.yaxis == "y"]
    assert {int(y) for t in copies for y in t.y} == {THREADED_ROWS.index("opencl-copies")}


def test_figure_extent_and_step_choice():
    fig = report_figure(two_runs(), step=1, extent_ms=33)
    assert tuple(fig.layout.xaxis.range) == tuple(fig.layout.xaxis2.range) == (0, 33.0)
    titles = [a.text for a in fig.layout.annotations]
    assert "step 1, 20.00 ms" in titles[0] and "step 1, 18.00 ms" in titles[1]
    with pytest.raises(ValueError, match="step 4"):
        report_figure(two_runs(), step=4)  # the serial run has no step 4
    with pytest.raises(ValueError):
        report_figure([])


def test_write_report_is_one_self_contained_file(tmp_path):
    path = write_report(two_runs(), tmp_path / "r" / "report.html", title="Two runs")
    text = path.read_text()
    assert "<title>Two runs</title>" in text
    assert not re.search(r"<script[^>]+src=", text)  # plotly.js is inlined
    assert len(text) > 1_000_000
    assert "Critical path of step 3" in text
    assert "Not available: the timeline has no dependency edges" in text  # the serial run
    assert "Predicted timeline" in text
    for heading in ("Step time", "Tasks", "Lanes", "Idle and wait by cause", "CPU/GPU overlap"):
        assert heading in text


# -- the report in a headless browser ----------------------------------------------------
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-logging=stderr",
    "--v=0",
    "--window-size=1400,1000",
    "--virtual-time-budget=10000",
    "--dump-dom",
]


def render(page, tmp_path) -> tuple[str, list[str]]:
    """The DOM of ``page`` after chromium ran its scripts, and the console messages."""
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip(
            "chromium not installed: the HTML report was not rendered in a browser "
            "(apt-get install chromium)"
        )
    profile = tmp_path / "chromium-profile"
    done = subprocess.run(
        [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", page.as_uri()],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    console = [line for line in done.stderr.splitlines() if re.search(r":CONSOLE[:(]", line)]
    return done.stdout, console


def javascript_errors(console: list[str]) -> list[str]:
    return [line for line in console if re.search(r"uncaught|error", line, re.IGNORECASE)]


def test_browser_check_sees_javascript_errors(tmp_path):
    page = tmp_path / "broken.html"
    page.write_text("<html><body><script>notAFunction();</script></body></html>")
    _, console = render(page, tmp_path)
    assert javascript_errors(console), "a JavaScript error went unnoticed; the check is blind"


def div(dom: str, div_id: str) -> str:
    """The part of ``dom`` from the element of id ``div_id`` to the next plot's div."""
    start = dom.index(f'id="{div_id}"')
    end = dom.find("<div id=", start + 1)
    return dom[start : end if end > 0 else len(dom)]


def test_report_renders_in_chromium(tmp_path):
    path = write_report(
        two_runs(), tmp_path / "report.html", follows={"serial, predicted": "threaded, copy"}
    )
    dom, console = render(path, tmp_path)
    assert javascript_errors(console) == []
    timelines = div(dom, "timelines")
    assert timelines.count('class="main-svg"') >= 1, "plotly drew nothing"
    ticks = re.findall(r'<g class="y\d*tick"><text[^>]*data-unformatted="([^"]*)"', timelines)
    assert ticks == THREADED_ROWS + SERIAL_ROWS
    bars = len(
        re.findall(r'<g class="point"><path d="M[\d.,-]+V[\d.-]+H[\d.-]+V[\d.-]+Z"', timelines)
    )
    path_spans = len(complete_critical_path(threaded(), 3)["spans"])
    assert bars == len(threaded().of_step(3)) + len(serial().of_step(0)) + path_spans
    # the critical path is drawn and in the legend; the predicted panel is tinted
    assert 'data-unformatted="critical path"' in timelines
    assert 'data-unformatted="critical path: waits"' in timelines
    assert "PREDICTED (replay from threaded, copy)" in timelines
    assert "fill: rgb(255, 196, 0)" in timelines
    assert "Critical path of step 3" in dom
    # a step series per timeline, each with stacked bars
    for i in (0, 1):
        series = div(dom, f"series-{i}")
        assert "Step time over the run by cause" in series
        assert 'class="point"' in series
    # comparison table and the step-time distributions on one axis
    assert 'class="comparison"' in dom and "within noise" in dom
    assert 'class="boxlayer' in div(dom, "distributions")
    assert 'class="predicted"' in dom  # the predicted section's styling


def test_clicking_a_step_redraws_the_timelines_in_chromium(tmp_path):
    path = write_report([("threaded", threaded())], tmp_path / "report.html")
    page = tmp_path / "clicked.html"
    script = "<script>window.addEventListener('load', function () { hetsimDrawStep(1); });"
    page.write_text(path.read_text().replace("</body>", script + "</script></body>"))
    dom, console = render(page, tmp_path)
    assert javascript_errors(console) == []
    timelines = div(dom, "timelines")
    assert "step 1, 20.00 ms" in timelines and "step 3, 22.00 ms" not in timelines
    assert "drawn: step 1" in dom


def test_profiles_imports_neither_the_simulation_nor_plotly():
    code = (
        "import sys, profiles; "
        "bad = [m for m in ('sim_tasks', 'kernels', 'plotly') if m in sys.modules]; "
        "assert not bad, bad"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


# -- a trimmed timeline: a window of a long run ------------------------------------------
def recorded_long_run(steps: int = 80) -> Timeline:
    """The threaded step recorded for ``steps`` steps of 20 + k % 7 ms by a recorder that
    kept the first 3 and the last 6 of them."""
    from profiles import Recorder
    from taskgraph import RunInfo, SpanKind

    rec = Recorder(keep_first=3, keep_last=6)
    meta = {"mode": "copy", "scene": "test", "edges": THREADED_EDGES}
    rec.on_run_start(RunInfo("step:test", tuple(THREADED_LANES), "threaded", meta))
    t0 = 7 * 10**12
    for k in range(steps):
        for lane, task, kind, start, end, detail in THREADED_STEP:
            rec.on_span(
                lane, k, task, SpanKind(kind), t0 + int(start * MS), t0 + int(end * MS), detail
            )
        duration = (20 + k % 7) * MS
        rec.on_step_end(k, t0, t0 + duration)
        t0 += duration
    return rec.timeline()


def test_report_of_a_trimmed_timeline_draws_kept_steps_and_tables_of_every_step(tmp_path):
    tl = recorded_long_run()
    assert tl.trimmed and tl.kept_steps_text() == "0-2, 74-79"
    shown = shown_step(tl)
    assert shown in {s for s, _, _ in tl.steps}
    fig = report_figure([("long", tl)])
    assert f"step {shown}," in fig.layout.annotations[0].text
    text = write_report([("long", tl)], tmp_path / "long.html").read_text()
    assert "Statistics of all 79 measured steps of the run" in text
    assert "0-2, 74-79" in text and "whole run" in text
    assert "Step time over the run" in text  # the series chart


def test_a_step_that_was_not_kept_is_a_clear_error():
    tl = recorded_long_run()
    with pytest.raises(ValueError, match=r"step 40 is not kept in this timeline: of the run's 80"):
        shown_step(tl, 40)
    with pytest.raises(ValueError, match="kept the events of steps 0-2, 74-79"):
        write_report([("long", tl)], "/nonexistent/never-written.html", step=40)
    with pytest.raises(ValueError, match=r"step 9 is not a completed step .*steps 0-4"):
        shown_step(threaded(), 9)


def test_the_queue_row_shows_the_clock_residual():
    from profiles.report import _row_label

    tl = Timeline(["gpu-control", "opencl-queue"], clock={"residual_ns": 2400})
    assert _row_label(tl, "opencl-queue") == "opencl-queue<br>clock ±2.4 µs"
    assert _row_label(tl, "gpu-control") == "gpu-control"
    assert _row_label(Timeline(["opencl-queue"]), "opencl-queue") == "opencl-queue"


# -- every kept step's figure, from events grouped by step once ---------------------------
def test_step_indexed_timelines_give_the_same_figures_and_tables():
    from profiles.report import make_panels, timeline_tables
    from profiles.report.page import _step_figures
    from profiles.report.series import series_figures
    from profiles.report.steps import indexed

    plain = [*two_runs(), ("long", recorded_long_run())]
    fast = [(label, indexed(tl)) for label, tl in plain]
    panels = {name: make_panels(tls, "max") for name, tls in (("plain", plain), ("fast", fast))}
    assert _step_figures(fast, panels["fast"], None) == _step_figures(plain, panels["plain"], None)
    assert series_figures(fast) == series_figures(plain)
    for p, q in zip(panels["plain"], panels["fast"], strict=True):
        assert timeline_tables(q.label, q.timeline, q.step) == timeline_tables(
            p.label, p.timeline, p.step
        )


def test_a_panel_at_another_step_is_the_panel_made_at_it():
    from profiles.report import Panel

    tl = threaded()
    panel = Panel.of("t", tl, "median")
    assert panel.step == 3
    for step in (1, 4, "max"):
        assert panel.at(step) == Panel.of("t", tl, step)
    with pytest.raises(ValueError, match="step 9 is not a completed step"):
        panel.at(9)
