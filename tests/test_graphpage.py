import re
import xml.etree.ElementTree as ET

import pytest
from test_report import javascript_errors, render

from profiles import Event, Timeline
from sim_tasks.app.graphpage import (
    format_bytes,
    lay_out,
    to_svg,
    write_graph_picture,
    write_step_graph_picture,
)
from sim_tasks.model.scene import load_scene
from taskgraph import TaskGraph

pytestmark = pytest.mark.timeout(300)
SVG = "{http://www.w3.org/2000/svg}"


def noop(ctx):
    pass


def diamond() -> TaskGraph:
    g = TaskGraph("diamond")
    g.add_task("a", noop, "gpu", writes=["x"])
    g.add_task("b", noop, "cpu", reads=["x"], writes=["y"])
    g.add_task("c", noop, "cpu", reads=["x"], writes=["z"])
    g.add_task("d", noop, "gpu", reads=["y", "z"])
    return g


def test_tasks_are_layered_by_topological_generation_with_medians():
    pic = lay_out(diamond(), medians_ms={"b": 2.0})
    ys = {name: y for name, (_, y) in pic.nodes.items()}
    assert ys["a"] < ys["b"] == ys["c"] < ys["d"]
    assert pic.labels["b"] == ["b", "median 2 ms"] and pic.labels["c"] == ["c"]
    assert {(u, v) for u, v, _ in pic.edges} == {("a", "b"), ("a", "c"), ("b", "d"), ("c", "d")}
    assert pic.kinds == {"a": "gpu", "b": "cpu", "c": "cpu", "d": "gpu"}
    assert format_bytes(512) == "512 B" and format_bytes(400_000) == "390.6 KiB"


def test_svg_has_a_legend_every_task_and_an_arrow_per_edge(tmp_path):
    root = ET.fromstring(to_svg(lay_out(diamond())))
    legend = root.find(f"{SVG}g[@class='legend']")
    assert legend is not None
    assert [t.text for t in legend.iter(f"{SVG}text")] == ["GPU task", "CPU task"]
    tasks = root.findall(f"{SVG}g[@class='task']")
    assert sorted(next(t.iter(f"{SVG}text")).text for t in tasks) == ["a", "b", "c", "d"]
    assert len(root.findall(f"{SVG}line[@class='edge']")) == 4


@pytest.mark.slow
def test_copy_mode_puts_bytes_on_the_edges_of_inserted_copies(tmp_path):
    path = write_step_graph_picture(load_scene("pile"), 2, "svg", "copy", tmp_path / "g.svg")
    root = ET.parse(path).getroot()
    moved = [t.text for t in root.iter(f"{SVG}text") if t.get("class") == "bytes"]
    assert moved and all(re.fullmatch(r"\d+(\.\d)? (B|KiB|MiB|GiB)", m) for m in moved)
    legend = [t.text for t in root.find(f"{SVG}g[@class='legend']").iter(f"{SVG}text")]
    assert "inserted by the memory mode (copy, map)" in legend
    shared = write_step_graph_picture(load_scene("pile"), 2, "svg", "shared", tmp_path / "s.svg")
    assert 'class="bytes"' not in shared.read_text()  # zero-copy: nothing crosses a bus


@pytest.mark.slow
def test_graph_page_renders_in_chromium_with_legend_and_medians(tmp_path):
    ms = 1_000_000
    tl = Timeline(
        lanes=["cpu-worker-0"],
        events=[Event(s, 0, "b", "cpu", 10 * s * ms, (10 * s + 3) * ms) for s in range(5)],
        steps=[(s, 10 * s * ms, (10 * s + 9) * ms) for s in range(5)],
    )
    path = write_graph_picture(diamond(), tmp_path / "g.html", "html", timeline=tl)
    dom, console = render(path, tmp_path)
    assert javascript_errors(console) == []
    assert dom.count('class="main-svg"') >= 1, "plotly drew nothing"
    assert 'class="legend"' in dom and "GPU task" in dom and "CPU task" in dom
    assert "median 3 ms" in dom


# -- drawn without a device: the graph the device's run plans ------------------------------
def drawn_from_a_simulation(scene, workers, fmt, mode, path, device) -> str:
    """The picture drawn from a device-bound Simulation's graph, planned by its memory
    policy (how ``hetsim graph --format svg|html`` drew it before it went device-free)."""
    from sim_tasks.model.simulation import Simulation

    sim = Simulation(scene, cpu_workers=workers, device=device, mode=mode)
    graph = sim.data.policy.plan(sim.graph, sim.data).graph
    title = f"{scene.name} step graph, {workers} CPU worker(s), {mode} memory"
    return write_graph_picture(graph, path, fmt, sim.data, None, title).read_text()


def without_div_ids(text: str) -> str:
    """An HTML page with plotly's div id (a fresh uuid4 each time) left out."""
    return re.sub(r"[0-9a-f]{8}(-[0-9a-f]{4}){3}-[0-9a-f]{12}", "ID", text)


@pytest.mark.slow
@pytest.mark.parametrize("scene_name", ["pile", "binary"])
@pytest.mark.parametrize("mode", ["shared", "mapped", "copy"])
def test_pictures_are_the_ones_drawn_from_the_devices_run(scene_name, mode, device, tmp_path):
    scene = load_scene(scene_name)
    for fmt in ("svg", "html"):
        drawn = write_step_graph_picture(scene, 3, fmt, mode, tmp_path / f"new.{fmt}").read_text()
        before = drawn_from_a_simulation(scene, 3, fmt, mode, tmp_path / f"old.{fmt}", device)
        assert without_div_ids(drawn) == without_div_ids(before)


def test_pictures_need_no_opencl_but_mode_shared_asks_a_device(monkeypatch, tmp_path):
    import pyopencl as cl

    from taskgraph import DeviceError

    def refuse(*args, **kwargs):
        raise AssertionError("the picture touched OpenCL")

    for name in ("get_platforms", "Context", "Program", "Kernel"):
        monkeypatch.setattr(cl, name, refuse)
    scene = load_scene("pile")
    for mode, fmt in (("none", "svg"), ("mapped", "svg"), ("copy", "svg"), ("copy", "html")):
        path = write_step_graph_picture(scene, 2, fmt, mode, tmp_path / f"{mode}.{fmt}")
        assert "pile step graph, 2 CPU worker(s)" in path.read_text()
    assert 'class="bytes"' in (tmp_path / "copy.svg").read_text()

    def no_device(*args, **kwargs):
        raise DeviceError("no OpenCL platform")

    monkeypatch.setattr("sim_tasks.app.drawing.open_device", no_device)
    with pytest.raises(DeviceError, match="--mode shared draws the device's zero-copy mechanism"):
        write_step_graph_picture(scene, 2, "svg", "shared", tmp_path / "shared.svg")


def test_mode_shared_asks_no_device_for_a_graph_without_device_tasks(monkeypatch, tmp_path):
    from taskgraph import DeviceError

    def no_device(*args, **kwargs):
        raise DeviceError("no OpenCL platform")

    monkeypatch.setattr("sim_tasks.app.drawing.open_device", no_device)
    from simscenes import large_only_scene

    scene = large_only_scene()  # large discs only: CPU tasks alone
    shared = write_step_graph_picture(scene, 2, "svg", "shared", tmp_path / "shared.svg")
    mapped = write_step_graph_picture(scene, 2, "svg", "mapped", tmp_path / "mapped.svg")
    assert shared.read_text() == mapped.read_text().replace("mapped memory", "shared memory")
    assert "collide_ll" in shared.read_text()
