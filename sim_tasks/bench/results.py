"""Results documents: their header (:func:`results_header`), reading and writing them
(:func:`load_results`, :func:`save_results`; :data:`FORMAT` and :data:`VERSION` name the
format) and comparing one with a baseline (:func:`compare`)."""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputFileError
from .environment import git_info, package_versions
from .figures import gate_verdict, limit_text, plain

FORMAT = "hetsim-bench"


VERSION = 1


class BenchFileError(InputFileError):
    """A results file that cannot be read; the message names the file."""


def results_header(
    suite: str, config: Mapping[str, Any], sections_run: Sequence[str]
) -> dict[str, Any]:
    """The keys every results document starts with, in this order: ``format`` and
    ``version``, ``suite`` (the suite's name: ``quick``, ``full``, ``matrix``...),
    ``config`` (what it ran with, plain data), ``sections_run``, ``created_utc`` (now,
    ISO 8601 to the second), ``git`` (:func:`~sim_tasks.bench.environment.git_info`:
    commit, branch, changed files) and ``versions``
    (:func:`~sim_tasks.bench.environment.package_versions`). The writer (the suite, the
    user-graph bench, the matrix) adds its sections after them, then ``machine``
    (:func:`~sim_tasks.bench.environment.machine_info`), ``figures``, ``targets`` and its
    timings."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "suite": suite,
        "config": dict(config),
        "sections_run": list(sections_run),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "git": git_info(),
        "versions": package_versions(),
    }


def load_results(path: str | Path) -> dict[str, Any]:
    """A results document written by ``hetsim bench --json``."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise BenchFileError(f"results file {str(path)!r} does not exist") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise BenchFileError(f"results file {str(path)!r} is not readable JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise BenchFileError(f"{path}: not a hetsim bench result (no format {FORMAT!r})")
    if not isinstance(data.get("figures"), dict):
        raise BenchFileError(f"{path}: has no 'figures' table")
    return data


def save_results(results: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2, allow_nan=False, default=_json_default) + "\n")
    return path


def _json_default(value: Any) -> Any:
    try:
        return plain(value)
    except (TypeError, ValueError):
        return str(value)


MACHINE_KEYS = ("cpu_model", "cores", "opencl_device")


def same_machine(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two results come from the same kind of machine (CPU model, cores, device)."""
    ma, mb = a.get("machine", {}), b.get("machine", {})
    return all(ma.get(k) == mb.get(k) for k in MACHINE_KEYS)


@dataclass
class Comparison:
    """The outcome of :func:`compare`: one row per figure, and the regressed ones."""

    rows: list[dict[str, Any]]
    same_machine: bool

    @property
    def regressions(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["verdict"] == "REGRESSED"]


def compare(baseline: dict[str, Any], current: dict[str, Any]) -> Comparison:
    """Compare every figure of ``current`` with the same figure of ``baseline`` using the
    gate ``current`` carries (:func:`gate_verdict`). Absolute times (``kind == "time"``)
    are not judged when the machines differ; figures in only one of them are listed."""
    machine = same_machine(baseline, current)
    old_figs, new_figs = baseline["figures"], current["figures"]
    rows = []
    for name, new in new_figs.items():
        old = old_figs.get(name)
        row = {
            "figure": name,
            "old": None if old is None else old.get("value"),
            "new": new.get("value"),
            "unit": new.get("unit"),
            "limit": limit_text(new),
        }
        if old is None:
            row["verdict"], row["change"] = "new", ""
        elif new.get("kind") == "time" and not machine:
            row["verdict"], row["change"] = "other machine", ""
        else:
            row["verdict"], row["change"] = gate_verdict(old, new)
        rows.append(row)
    for name, old in old_figs.items():
        if name not in new_figs:
            rows.append(
                {
                    "figure": name,
                    "old": old.get("value"),
                    "new": None,
                    "unit": old.get("unit"),
                    "limit": "",
                    "verdict": "not measured",
                    "change": "",
                }
            )
    return Comparison(rows, machine)
