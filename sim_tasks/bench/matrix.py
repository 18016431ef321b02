"""``hetsim bench --matrix FILE``: a benchmark over a list of configurations, one Dask
task each (or one after the other in process), each result saying which machine ran it.

The file is TOML (``[[config]]`` tables) or JSON (a list of objects, or ``{"config":
[...]}``). A configuration benchmarks a scene or a user's graph:

- scene: ``scene`` (a preset or TOML file; default ``paper``) or ``n`` (that many small
  discs, :func:`sim_tasks.bench.scenes.scaling_scene`), with ``precision``, ``mode``,
  ``cpu_workers``, ``steps`` (default 100, 40 with ``--quick``) and ``repeats``
  (default 1): the median step and its spread over every measured step of the runs;
- graph: ``graph = "MOD:build"`` and optionally ``reference``, ``mode``, ``cpu_workers``
  (:func:`sim_tasks.bench.usergraph.run_graph_bench`): that benchmark's figures.

A list value expands into one configuration per element (the product over every listed
key): ``{scene = "paper", mode = ["shared", "copy"], cpu_workers = [1, 2]}`` is four.
Each configuration's figures are named ``matrix.<host>.<name>.*``, so a baseline gates
a configuration only against the same configuration on the same host.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

from ..errors import OptionError
from .figures import TIME_FACTOR, figure
from .results import BenchFileError, results_header

SCENE_KEYS = {"name", "scene", "n", "precision", "mode", "cpu_workers", "steps", "repeats"}
GRAPH_KEYS = {"name", "graph", "reference", "mode", "cpu_workers"}


def load_matrix(path: str | Path) -> list[dict[str, Any]]:
    """The configurations of a matrix file, lists expanded, each with a unique ``name``.

    Raises:
        BenchFileError: the file is missing, not TOML/JSON, or not a list of tables.
        OptionError: a configuration with a key it does not take (named with its index).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise BenchFileError(f"matrix file {str(path)!r} cannot be read: {exc.strerror}") from None
    try:
        if path.suffix == ".toml":
            from ..model.scene.reader import tomllib

            data: Any = tomllib.loads(text)
        else:
            data = json.loads(text)
    except ValueError as exc:
        raise BenchFileError(f"matrix file {str(path)!r} is not valid: {exc}") from None
    if isinstance(data, dict):
        data = data.get("config")
    if not isinstance(data, list) or not data or not all(isinstance(c, dict) for c in data):
        raise BenchFileError(
            f"matrix file {str(path)!r}: expected a list of configurations ([[config]] "
            "tables in TOML, a list of objects in JSON)"
        )
    out: list[dict[str, Any]] = []
    for i, entry in enumerate(data):
        allowed = GRAPH_KEYS if "graph" in entry else SCENE_KEYS
        unknown = sorted(set(entry) - allowed)
        if unknown:
            raise OptionError(
                f"matrix file {str(path)!r}, configuration {i}: unknown key(s) {unknown}; "
                f"it takes {sorted(allowed)}"
            )
        listed = [k for k, v in entry.items() if isinstance(v, list)]
        for values in itertools.product(*(entry[k] for k in listed)):
            config = {**entry, **dict(zip(listed, values, strict=True))}
            config["name"] = _name(config, entry.get("name"), listed)
            out.append(config)
    names = [c["name"] for c in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise OptionError(f"matrix file {str(path)!r}: two configurations named {dup}")
    return out


def _name(config: dict[str, Any], given: str | None, listed: list[str]) -> str:
    """``given`` with the values of the expanded keys, else the scene, ``n<N>`` or the
    graph's function with the precision, mode and workers that are set."""
    if given:
        return given + "".join(f",{k}={config[k]}" for k in listed)
    if "graph" in config:
        base = str(config["graph"]).rpartition(":")[2]
    elif "n" in config:
        base = f"n{config['n']}"
    else:
        base = str(config.get("scene", "paper"))
        base = Path(base).stem if base.endswith(".toml") else base
    keys = ("precision", "mode", "cpu_workers")
    return ",".join([base] + [f"{k}={config[k]}" for k in keys if k in config])


def matrix_run(config: dict[str, Any], quick: bool) -> dict[str, Any]:
    """Run one configuration (module docstring); returns its facts and figures (names
    without the ``matrix.<host>.<name>`` prefix)."""
    if "graph" in config:
        from dataclasses import replace

        from .usergraph import QUICK_GRAPH, GraphBenchConfig, run_graph_bench

        base = QUICK_GRAPH if quick else GraphBenchConfig()
        gconf = replace(base, cpu_workers=config.get("cpu_workers"), mode=config.get("mode"))
        results = run_graph_bench(config["graph"], config.get("reference"), gconf)
        graph_name = results["graph"]["graph"]
        prefix = f"graph.{graph_name}."
        figs = {k[len(prefix) :]: v for k, v in results["figures"].items()}
        return {"kind": "graph", "step_ms": results["graph"]["step_ms"], "figures": figs}
    from profiles.stats import percentiles
    from sim_tasks.app.runner import run_scene
    from sim_tasks.model.scene import load_scene
    from sim_tasks.studies.cluster import pocl_threads_here

    from .scenes import scaling_scene

    scene = (
        scaling_scene(int(config["n"]))
        if "n" in config
        else load_scene(config.get("scene", "paper"))
    )
    if "precision" in config:
        scene = scene.with_(precision=config["precision"])
    steps = int(config.get("steps", 40 if quick else 100))
    steps_ms: list[float] = []
    summary: dict[str, Any] = {}
    for _ in range(int(config.get("repeats", 1))):
        result = run_scene(
            scene,
            steps,
            cpu_workers=config.get("cpu_workers"),
            mode=config.get("mode"),
            progress=False,
            pocl_threads=pocl_threads_here(),
        )
        summary = result.summary
        skip = summary["warmup_steps"]
        steps_ms += [(end - start) * 1e-6 for s, start, end in result.timeline.steps if s >= skip]
    step = percentiles(steps_ms)
    return {
        "kind": "scene",
        "scene": scene.name,
        "particles": summary.get("particles"),
        "mode": summary.get("mode"),
        "cpu_workers": summary.get("cpu_workers"),
        "pocl_threads": summary.get("pocl_threads"),
        "step_ms": step,
        "figures": {
            "step_ms": figure(step["median"], "ms", "time", factor=TIME_FACTOR),
            "step_p10_ms": figure(step["p10"], "ms", "info"),
            "step_p90_ms": figure(step["p90"], "ms", "info"),
        },
    }


def run_matrix(
    path: str | Path, workers: int | None = None, cluster: str | None = None, quick: bool = False
) -> dict[str, Any]:
    """Every configuration of the matrix file as one run of a study
    (:func:`sim_tasks.studies.cluster.open_pool`); returns a results document whose
    ``matrix`` lists each configuration's outcome and machine, and whose figures are
    ``matrix.<host>.<name>.*``."""
    import time

    from sim_tasks.studies.cluster import Run, StudyProgress, open_pool

    from .environment import machine_info

    configs = load_matrix(path)
    t0 = time.perf_counter()
    rows: dict[str, dict[str, Any]] = {}
    with open_pool(workers, cluster) as pool:
        ran_on = pool.describe()
        progress = StudyProgress(len(configs), "matrix", lines=True)
        runs = [Run(c["name"], matrix_run, (c, quick)) for c in configs]
        try:
            for o in pool.run(runs, progress):
                rows[o.key] = {"name": o.key, "ok": o.ok, "error": o.error, "machine": o.machine}
                rows[o.key].update(o.value or {})
        finally:
            progress.close()
    figures: dict[str, Any] = {}
    matrix = []
    for c in configs:
        row = rows[c["name"]]
        row["config"] = c
        host = row["machine"].get("host", "unknown")
        for fig, value in row.pop("figures", {}).items():
            figures[f"matrix.{host}.{c['name']}.{fig}"] = value
        matrix.append(row)
    return {
        **results_header("matrix", {"file": str(path), "quick": quick}, ["matrix"]),
        "ran_on": ran_on,
        "matrix": matrix,
        "machine": machine_info(),
        "figures": figures,
        "targets": [],
        "wall_s": time.perf_counter() - t0,
    }


def format_matrix(results: dict[str, Any]) -> str:
    """Per machine, each configuration's median step [p10, p90] or its error."""
    from sim_tasks.studies.cluster import RunOutcome, by_machine

    rows = {r["name"]: r for r in results["matrix"]}
    outcomes = [RunOutcome(r["name"], r, r["error"], r["machine"]) for r in rows.values()]
    lines = [f"bench matrix ({results['config']['file']}), {results['ran_on']}:"]
    for machine, group in by_machine(outcomes).items():
        lines.append(f"on {machine}:")
        for o in group:
            r = rows[o.key]
            if not o.ok:
                lines.append(f"  {o.key:<40} FAILED  {o.error}")
                continue
            st = r["step_ms"]
            lines.append(
                f"  {o.key:<40} step {st['median']:8.3f} ms [{st['p10']:.3f}, {st['p90']:.3f}]"
            )
    return "\n".join(lines)
