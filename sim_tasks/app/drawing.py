"""The step graph as text: Mermaid (renders in Markdown viewers) or Graphviz DOT."""

from __future__ import annotations

from taskgraph import TaskGraph

from ..model.scene import Scene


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
    """The step graph of ``scene`` with ``cpu_workers`` workers, as text; with ``mode``
    ``shared`` or ``copy``, the graph that runs, with the memory mode's inserted tasks."""
    from ..model.simulation import Simulation

    sim = Simulation(scene, cpu_workers=cpu_workers, mode=None if mode == "none" else mode)
    policy = sim.data.policy
    assert policy is not None  # a Simulation always attaches one
    graph = sim.graph if mode == "none" else policy.plan(sim.graph, sim.data).graph
    return graph_text(graph, fmt)
