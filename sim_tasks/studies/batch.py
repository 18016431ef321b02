"""``hetsim batch``: many scenes, one run each, in this process or on a Dask cluster.

Each scene (a preset, a TOML file, or every ``*.toml`` of a folder) runs through
:func:`sim_tasks.app.runner.run_scene` into its own folder ``OUT/<name>/`` (the run's
usual files), as one run of a study (:mod:`sim_tasks.studies.cluster`). As each run
completes the client writes its record, ``OUT/<name>/run.json``, atomically; at the end
(or when interrupted) ``OUT/batch.json`` gathers the records and ``OUT/batch.html``
shows them as a table grouped by machine, with each run's step time or its error.

A run that fails (a scene that does not load, a guard error) is recorded with its
one-line error and the others go on. ``resume`` skips every scene whose ``run.json``
records a success, so an interrupted batch, run again with ``--resume``, runs only what
is left (failed runs included).
"""

from __future__ import annotations

import html
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..app.outputs import write_json
from ..errors import OptionError, OutputError
from .cluster import RunOutcome, StudyProgress, by_machine, open_pool

RECORD = "run.json"


def batch_scenes(items: Sequence[str]) -> list[tuple[str, str]]:
    """``(name, scene)`` of each item: a preset or a TOML file as it is, a folder as its
    ``*.toml`` files in name order. Names are the file stems (presets: the name), made
    unique with ``-2``, ``-3``...

    Raises:
        OptionError: a folder without TOML files.
    """
    found: list[str] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            tomls = sorted(str(p) for p in path.glob("*.toml"))
            if not tomls:
                raise OptionError(f"batch: folder {item!r} holds no *.toml scene")
            found += tomls
        else:
            found.append(item)
    named: list[tuple[str, str]] = []
    used: set[str] = set()
    for scene in found:
        base = Path(scene).stem if scene.endswith(".toml") else scene
        name, k = base, 1
        while name in used:
            k += 1
            name = f"{base}-{k}"
        used.add(name)
        named.append((name, scene))
    return named


def run_one(scene_ref: str, steps: int, out: str, cpu_workers: int | None, mode: str | None):
    """Load ``scene_ref`` and run it ``steps`` steps into ``out`` (replacing the files of
    an earlier attempt there: a run whose worker died is run again). Returns the facts of
    the run's summary a batch table shows; raises what loading or running raised."""
    from ..app.runner import run_scene
    from ..model.scene import load_scene
    from .cluster import pocl_threads_here

    scene = load_scene(scene_ref, cpu_workers=cpu_workers)
    result = run_scene(
        scene,
        steps,
        cpu_workers=cpu_workers,
        mode=mode,
        out=out,
        force=True,
        progress=False,
        pocl_threads=pocl_threads_here(),
    )
    s = result.summary
    return {
        "scene": s.get("scene"),
        "steps": s.get("steps"),
        "mode": s.get("mode"),
        "cpu_workers": s.get("cpu_workers"),
        "pocl_threads": s.get("pocl_threads"),
        "particles": s.get("particles"),
        "step_ms": s.get("step_ms"),
    }


def record_of(name: str, scene: str, outcome: RunOutcome) -> dict[str, Any]:
    return {
        "name": name,
        "scene": scene,
        "ok": outcome.ok,
        "error": outcome.error,
        "result": outcome.value,
        "machine": outcome.machine,
        "wall_s": outcome.wall_s,
    }


def _finished(out: Path, name: str) -> dict[str, Any] | None:
    """The record of a successful earlier run of ``name`` in ``out``, else None."""
    try:
        record = json.loads((out / name / RECORD).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return record if isinstance(record, dict) and record.get("ok") else None


def run_batch(
    items: Sequence[str],
    steps: int,
    out: str | Path,
    workers: int | None = None,
    cluster: str | None = None,
    resume: bool = False,
    force: bool = False,
    cpu_workers: int | None = None,
    mode: str | None = None,
    log=print,
) -> dict[str, Any]:
    """Run every scene of ``items`` (:func:`batch_scenes`) for ``steps`` steps under
    ``out`` (module docstring); returns ``batch.json``'s content.

    Raises:
        OutputError: ``out`` holds an earlier batch and neither ``resume`` nor ``force``.
        KeyboardInterrupt: after writing ``batch.json`` of the runs finished so far.
    """
    if steps < 1:
        raise OptionError(f"--steps must be at least 1, got {steps}")
    scenes = batch_scenes(items)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {str(out)!r} is a file, not a folder")
    earlier = (out / "batch.json").exists() or any(
        (out / name / RECORD).exists() for name, _ in scenes
    )
    if earlier and not (resume or force):
        raise OutputError(
            f"--out {str(out)!r} holds an earlier batch; pass --resume to run only what it "
            "has not finished, or --force to run everything again"
        )
    records: dict[str, dict[str, Any]] = {}
    if resume:
        for name, _ in scenes:
            done = _finished(out, name)
            if done is not None:
                records[name] = done
        if records:
            log(f"resume: {len(records)} of {len(scenes)} runs already finished, skipped")
    todo = [(name, scene) for name, scene in scenes if name not in records]
    from .cluster import Run

    runs = [
        Run(name, run_one, (scene, steps, str(out / name), cpu_workers, mode))
        for name, scene in todo
    ]
    source = dict(todo)
    t0 = time.perf_counter()
    interrupted = False
    with open_pool(workers, cluster) as pool:
        log(f"batch: {len(runs)} runs of {steps} steps, {pool.describe()}")
        progress = StudyProgress(len(runs), "batch", lines=True)
        try:
            for outcome in pool.run(runs, progress):
                record = record_of(outcome.key, source[outcome.key], outcome)
                write_json(out / outcome.key / RECORD, record)
                records[outcome.key] = record
        except KeyboardInterrupt:
            interrupted = True
            log(
                f"batch: interrupted; the {len(records)} finished runs are in {out}: the "
                "same command with --resume runs the rest"
            )
        finally:
            progress.close()
    batch = {
        "steps": steps,
        "scenes": [name for name, _ in scenes],
        "runs": [records[name] for name, _ in scenes if name in records],
        "missing": [name for name, _ in scenes if name not in records],
        "failed": sum(1 for r in records.values() if not r["ok"]),
        "interrupted": interrupted,
        "wall_s": time.perf_counter() - t0,
    }
    write_json(out / "batch.json", batch)
    write_html(batch, out / "batch.html")
    if interrupted:
        raise KeyboardInterrupt
    return batch


def _as_outcome(record: dict[str, Any]) -> RunOutcome:
    return RunOutcome(record["name"], record.get("result"), record.get("error"), record["machine"])


def format_batch(batch: dict[str, Any]) -> str:
    """The terminal table: per machine, each run's median step or its error."""
    lines = []
    groups = by_machine(_as_outcome(r) for r in batch["runs"])
    for machine, outcomes in groups.items():
        lines.append(f"on {machine}:")
        for o in outcomes:
            if o.ok:
                step = o.value.get("step_ms") or {}
                lines.append(
                    f"  {o.key:<24} ok      step {step.get('median', float('nan')):8.3f} ms "
                    f"[{step.get('p10', float('nan')):.3f}, {step.get('p90', float('nan')):.3f}]"
                )
            else:
                lines.append(f"  {o.key:<24} FAILED  {o.error}")
    if batch["missing"]:
        lines.append(f"not run: {', '.join(batch['missing'])}")
    lines.append(
        f"{len(batch['runs']) - batch['failed']} ok, {batch['failed']} failed of "
        f"{len(batch['scenes'])} runs"
    )
    return "\n".join(lines)


def write_html(batch: dict[str, Any], path: Path) -> Path:
    """``batch.html``: one table per machine, a row per run (step time or error)."""
    e = html.escape
    parts = [
        "<!doctype html><meta charset='utf-8'><title>hetsim batch</title>",
        "<style>body{font-family:sans-serif} td,th{padding:2px 8px;text-align:left}"
        " .failed{color:#b00}</style>",
        f"<h1>hetsim batch: {len(batch['runs'])} of {len(batch['scenes'])} runs, "
        f"{batch['failed']} failed, {batch['steps']} steps each</h1>",
    ]
    groups = by_machine(_as_outcome(r) for r in batch["runs"])
    recs = {r["name"]: r for r in batch["runs"]}
    for machine, outcomes in groups.items():
        parts.append(
            f"<h2>{e(machine)}</h2><table><tr><th>run</th><th>scene</th>"
            "<th>median step (ms)</th><th>p10</th><th>p90</th><th>wall (s)</th>"
            "<th>error</th></tr>"
        )
        for o in outcomes:
            r = recs[o.key]
            step = (o.value or {}).get("step_ms") or {}
            cells = [
                o.key,
                r["scene"],
                *(
                    f"{step[k]:.3f}" if step.get(k) is not None else ""
                    for k in ("median", "p10", "p90")
                ),
                f"{r['wall_s']:.1f}",
                o.error or "",
            ]
            cls = "" if o.ok else " class='failed'"
            parts.append(f"<tr{cls}>" + "".join(f"<td>{e(str(c))}</td>" for c in cells) + "</tr>")
        parts.append("</table>")
    if batch["missing"]:
        parts.append(f"<p>not run: {e(', '.join(batch['missing']))}</p>")
    text = "\n".join(parts) + "\n"
    from ..app.outputs import atomic_write

    return atomic_write(path, lambda tmp: tmp.write_text(text))


def cmd_batch(args) -> int:
    """``hetsim batch``: 0 when every run succeeded, 1 when one failed."""
    batch = run_batch(
        args.scenes,
        args.steps,
        args.out,
        workers=args.workers,
        cluster=args.cluster,
        resume=args.resume,
        force=args.force,
        cpu_workers=args.cpu_workers,
        mode=args.mode,
    )
    print(format_batch(batch))
    print(f"\nwrote {Path(args.out) / 'batch.json'} and {Path(args.out) / 'batch.html'}")
    return 1 if batch["failed"] else 0
