"""The step graph as text: Mermaid (renders in Markdown viewers) or Graphviz DOT."""

from __future__ import annotations

from taskgraph import DeviceError, TaskGraph, open_device, plan_replay, policy_for

from ..model.scene import Scene
from ..model.stepgraph import StepGraph


def _id(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name)


def graph_text(graph: TaskGraph, fmt: str = "mermaid") -> str:
    """``graph``'s scheduling edges (the transitive reduction) in ``fmt``."""
    dag = graph.scheduling_dag()
    order = {name: i for i, name in enumerate(graph.names)}
    edges = sorted(dag.edges(), key=lambda e: (order[e[0]], order[e[1]]))
    if fmt == "dot":
        lines = [f'digraph "{graph.name}" {{', "  rankdir=TB;"]
        for t in graph:
            color = "lightblue" if t.affinity.value == "gpu" else "palegreen"
            color = "lightgray" if t.meta.get("sync") else color
            lines.append(f'  {_id(t.name)} [label="{t.name}", style=filled, fillcolor={color}];')
        lines += [f"  {_id(u)} -> {_id(v)};" for u, v in edges]
        return "\n".join(lines + ["}"])
    if fmt != "mermaid":
        raise ValueError(f"format must be 'mermaid' or 'dot', got {fmt!r}")
    lines = ["flowchart TD"]
    for t in graph:
        cls = "sync" if t.meta.get("sync") else t.affinity.value
        lines.append(f'  {_id(t.name)}["{t.name}"]:::{cls}')
    lines += [f"  {_id(u)} --> {_id(v)}" for u, v in edges]
    lines += [
        "  classDef gpu fill:#9cc3ff",
        "  classDef cpu fill:#a8e6a1",
        "  classDef sync fill:#d0d0d0",
    ]
    return "\n".join(lines)


def step_graph_text(
    scene: Scene, cpu_workers: int, fmt: str = "mermaid", mode: str = "none"
) -> str:
    """The step graph of ``scene`` with ``cpu_workers`` workers as text
    (:func:`planned_graph` of ``mode``).

    Raises:
        DeviceError: ``mode`` ``shared`` and no OpenCL device to ask.
        GraphError: ``mode`` ``shared`` on a device without zero-copy memory.
    """
    return graph_text(planned_graph(StepGraph(scene, cpu_workers), mode), fmt)


def planned_graph(steps: StepGraph, mode: str = "none") -> TaskGraph:
    """The graph of ``steps``, built without a device (``sim_tasks.model.stepgraph``).
    With ``mode`` ``mapped`` or ``copy``, the graph that runs, with the memory mode's
    inserted tasks, planned as the memory policies plan them (``taskgraph.plan_replay``);
    ``shared`` is the device's best zero-copy mechanism, so it asks the device which
    (SVM inserts no task; mapped buffers insert maps), unless no task can run on the
    device (a scene without small discs): then neither inserts a task, and no device is
    asked. ``none``: the graph as built.

    Raises:
        DeviceError: ``mode`` ``shared``, a task that can run on the device, and no
            OpenCL device to ask.
        GraphError: ``mode`` ``shared`` on a device without zero-copy memory.
    """
    if mode == "none":
        return steps.graph
    if mode == "shared":
        on_device = any(t.affinity.value in ("gpu", "any") for t in steps.graph)
        memory = _shared_mechanism() if on_device else "svm"
    else:
        memory = mode
    return plan_replay(steps.describe(), memory).graph


def _shared_mechanism() -> str:
    """``svm`` or ``mapped``: what ``shared`` is on the device ``open_device`` opens."""
    try:
        device = open_device()
    except DeviceError as exc:
        raise DeviceError(
            f"--mode shared draws the device's zero-copy mechanism (SVM or mapped "
            f"buffers), and there is no device to ask ({exc}); --mode mapped draws the "
            "maps without one"
        ) from None
    return policy_for("shared", device).name
