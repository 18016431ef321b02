"""The step graph as a picture: a self-contained SVG or HTML (plotly) file with a legend.

Tasks are drawn in layers, one per topological generation of the scheduling edges (the
transitive reduction): a task's layer is the length of the longest chain of tasks before
it. Colours say where a task runs: the GPU (blue), the CPU (green), or a task the memory
mode inserted to move data (grey). In copy mode each edge out of an inserted copy carries
the bytes it moves; given a timeline, each task shows its measured median work time per
step (ms, :func:`profiles.task_stats`).
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import networkx as nx

from taskgraph import TaskGraph
from taskgraph.task import Affinity

#: Fill colour and legend text per kind of task.
KINDS = {
    "gpu": ("#9cc3ff", "GPU task"),
    "cpu": ("#a8e6a1", "CPU task"),
    "sync": ("#d0d0d0", "inserted by the memory mode (copy, map)"),
}
NODE_W, NODE_H, GAP_X, GAP_Y, MARGIN = 170, 44, 24, 56, 20
LEGEND_H = 28


@dataclass
class Picture:
    """A laid-out graph: per task its ``(x, y)`` centre (px), kind and label lines; per
    edge its ``(u, v)`` and label ("" for none); the canvas size (px)."""

    title: str
    nodes: dict[str, tuple[float, float]] = field(default_factory=dict)
    kinds: dict[str, str] = field(default_factory=dict)
    labels: dict[str, list[str]] = field(default_factory=dict)
    edges: list[tuple[str, str, str]] = field(default_factory=list)
    width: float = 0.0
    height: float = 0.0


def format_bytes(n: int) -> str:
    """``n`` bytes with a binary prefix: "512 B", "195.3 KiB", "1.5 MiB"."""
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if value < 1024 or unit == "GiB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    raise AssertionError("unreachable")


def handle_bytes(data: Any, task_handles: tuple[str, ...]) -> int:
    """The bytes of the handles a copy task writes (``name@host`` / ``name@device``,
    with or without a ``[k/n]`` part: the whole handle moves). ``data`` maps a handle's
    name to something with ``nbytes``: a :class:`~taskgraph.DataStore` or
    :attr:`StepGraph.handles <sim_tasks.model.stepgraph.StepGraph>`."""
    total = 0
    for h in task_handles:
        base = h.split("@")[0]
        total += int(data[base].nbytes)
    return total


def lay_out(
    graph: TaskGraph,
    data: Any = None,
    medians_ms: dict[str, float] | None = None,
    title: str = "",
) -> Picture:
    """Positions, labels and edge labels of ``graph`` (module docstring). ``data`` (the
    graph's :class:`~taskgraph.DataStore`, or its ``StepGraph.handles``: see
    :func:`handle_bytes`) gives the bytes on edges out of inserted tasks; ``medians_ms``
    the time shown on each task that has one."""
    dag = graph.scheduling_dag()
    pic = Picture(title or graph.name)
    layers = [sorted(g, key=graph.names.index) for g in nx.topological_generations(dag)]
    widest = max((len(layer) for layer in layers), default=1)
    pic.width = 2 * MARGIN + widest * NODE_W + (widest - 1) * GAP_X
    pic.height = 2 * MARGIN + LEGEND_H + len(layers) * (NODE_H + GAP_Y)
    moved: dict[str, str] = {}
    for y, layer in enumerate(layers):
        row_w = len(layer) * NODE_W + (len(layer) - 1) * GAP_X
        left = (pic.width - row_w) / 2
        for x, name in enumerate(layer):
            task = graph[name]
            kind = "sync" if task.meta.get("sync") else Affinity.parse(task.affinity, name).value
            pic.nodes[name] = (
                left + x * (NODE_W + GAP_X) + NODE_W / 2,
                MARGIN + LEGEND_H + y * (NODE_H + GAP_Y) + NODE_H / 2,
            )
            pic.kinds[name] = kind
            lines = [name]
            if medians_ms is not None and name in medians_ms:
                lines.append(f"median {medians_ms[name]:.3g} ms")
            if kind == "sync" and data is not None and task.writes:
                moved[name] = format_bytes(handle_bytes(data, task.writes))
                lines.append(moved[name])
            pic.labels[name] = lines
    order = {name: i for i, name in enumerate(graph.names)}
    for u, v in sorted(dag.edges(), key=lambda e: (order[e[0]], order[e[1]])):
        pic.edges.append((u, v, moved.get(u, "")))
    return pic


def to_svg(pic: Picture) -> str:
    """The picture as a standalone SVG document (no script, no external reference)."""
    esc = html.escape
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{pic.width:.0f}" '
        f'height="{pic.height:.0f}" viewBox="0 0 {pic.width:.0f} {pic.height:.0f}" '
        'font-family="sans-serif" font-size="12">',
        f"<title>{esc(pic.title)}</title>",
        '<defs><marker id="arrow" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="7" '
        'markerHeight="7" orient="auto"><path d="M0,0 L10,5 L0,10 z" fill="#555"/></marker>'
        "</defs>",
        '<rect width="100%" height="100%" fill="white"/>',
    ]
    x = MARGIN
    out.append('<g class="legend">')
    for kind, (fill, text) in KINDS.items():
        if kind not in pic.kinds.values():
            continue
        out.append(
            f'<rect x="{x}" y="{MARGIN - 12}" width="14" height="14" fill="{fill}" '
            f'stroke="#555"/><text x="{x + 20}" y="{MARGIN}">{esc(text)}</text>'
        )
        x += 30 + 7 * len(text)
    out.append("</g>")
    for u, v, label in pic.edges:
        (x1, y1), (x2, y2) = pic.nodes[u], pic.nodes[v]
        y1, y2 = y1 + NODE_H / 2, y2 - NODE_H / 2
        out.append(
            f'<line class="edge" x1="{x1:.1f}" y1="{y1:.1f}" x2="{x2:.1f}" y2="{y2:.1f}" '
            'stroke="#555" marker-end="url(#arrow)"/>'
        )
        if label:
            out.append(
                f'<text class="bytes" x="{x1 + 0.3 * (x2 - x1) + 4:.1f}" '
                f'y="{y1 + 0.3 * (y2 - y1):.1f}" '
                f'fill="#a33">{esc(label)}</text>'
            )
    for name, (cx, cy) in pic.nodes.items():
        fill = KINDS[pic.kinds[name]][0]
        out.append(
            f'<g class="task"><rect x="{cx - NODE_W / 2:.1f}" y="{cy - NODE_H / 2:.1f}" '
            f'width="{NODE_W}" height="{NODE_H}" rx="6" fill="{fill}" stroke="#555"/>'
        )
        lines = pic.labels[name]
        top = cy - 7 * (len(lines) - 1) + 4
        for i, line in enumerate(lines):
            weight = ' font-weight="bold"' if i == 0 else ""
            out.append(
                f'<text x="{cx:.1f}" y="{top + 14 * i:.1f}" text-anchor="middle"{weight}>'
                f"{esc(line)}</text>"
            )
        out.append("</g>")
    out.append("</svg>")
    return "\n".join(out)


def to_html(pic: Picture) -> str:
    """The picture as a self-contained HTML page (plotly inlined: opens offline)."""
    import plotly.graph_objects as go

    fig = go.Figure()
    xs: list[float | None] = []
    ys: list[float | None] = []
    for u, v, _ in pic.edges:
        (x1, y1), (x2, y2) = pic.nodes[u], pic.nodes[v]
        xs += [x1, x2, None]
        ys += [y1 + NODE_H / 2, y2 - NODE_H / 2, None]
    fig.add_trace(
        go.Scatter(
            x=xs, y=ys, mode="lines", line={"color": "#888"}, hoverinfo="skip", name="dependency"
        )
    )
    for u, v, label in pic.edges:
        (x1, y1), (x2, y2) = pic.nodes[u], pic.nodes[v]
        fig.add_annotation(
            x=x2,
            y=y2 - NODE_H / 2,
            ax=x1,
            ay=y1 + NODE_H / 2,
            xref="x",
            yref="y",
            axref="x",
            ayref="y",
            showarrow=True,
            arrowhead=2,
            arrowcolor="#888",
            text="",
        )
        if label:
            fig.add_annotation(
                x=(x1 + x2) / 2,
                y=(y1 + y2) / 2,
                text=label,
                showarrow=False,
                font={"color": "#a33"},
            )
    for kind, (fill, text) in KINDS.items():
        names = [n for n, k in pic.kinds.items() if k == kind]
        if not names:
            continue
        fig.add_trace(
            go.Scatter(
                x=[pic.nodes[n][0] for n in names],
                y=[pic.nodes[n][1] for n in names],
                mode="markers+text",
                marker={
                    "symbol": "square",
                    "size": 34,
                    "color": fill,
                    "line": {"color": "#555", "width": 1},
                },
                text=["<br>".join(pic.labels[n]) for n in names],
                textposition="middle right",
                hovertext=["<br>".join(pic.labels[n]) for n in names],
                hoverinfo="text",
                name=text,
            )
        )
    fig.update_layout(
        title=pic.title,
        template="plotly_white",
        autosize=True,
        height=max(400, pic.height),
        legend={"orientation": "h", "y": 1.02, "yanchor": "bottom"},
        xaxis={"visible": False, "range": [0, pic.width + NODE_W]},
        yaxis={"visible": False, "autorange": "reversed"},
        margin={"l": 10, "r": 10, "t": 80, "b": 10},
    )
    return fig.to_html(include_plotlyjs=True, full_html=True, config={"responsive": True})


def write_graph_picture(
    graph: TaskGraph,
    path: str | Path,
    fmt: str,
    data: Any = None,
    timeline: Any = None,
    title: str = "",
) -> Path:
    """Write ``graph`` as ``fmt`` ("svg" or "html") to ``path``; with ``timeline`` (a
    :class:`~profiles.Timeline` of a run of it), each task shows its measured median
    work time over the steps after the first. Returns the path."""
    medians = None
    if timeline is not None:
        from profiles import task_stats
        from profiles.stats import default_skip_steps

        tl = timeline
        medians = {t: s["median_ms"] for t, s in task_stats(tl, default_skip_steps(tl)).items()}
    pic = lay_out(graph, data, medians, title)
    text = to_svg(pic) if fmt == "svg" else to_html(pic)
    path = Path(path)
    path.write_text(text)
    return path


def write_step_graph_picture(
    scene: Any,
    cpu_workers: int,
    fmt: str,
    mode: str,
    path: str | Path,
    timeline: Any = None,
) -> Path:
    """``hetsim graph --format svg|html``: the step graph of ``scene`` (with ``mode``
    ``shared``, ``mapped`` or ``copy``, the graph that runs, its inserted tasks and, in
    copy mode, the bytes each copy moves) drawn to ``path``. Built without a device
    (:func:`~sim_tasks.app.drawing.planned_graph`), except that ``shared`` asks the
    device for its zero-copy mechanism.

    Raises:
        DeviceError: ``mode`` ``shared`` and no OpenCL device to ask.
        GraphError: ``mode`` ``shared`` on a device without zero-copy memory.
    """
    from ..model.stepgraph import StepGraph
    from .drawing import planned_graph

    steps = StepGraph(scene, cpu_workers)
    graph = planned_graph(steps, mode)
    title = f"{scene.name} step graph, {cpu_workers} CPU worker(s)"
    title += f", {mode} memory" if mode != "none" else ""
    return write_graph_picture(graph, path, fmt, steps.handles, timeline, title)
