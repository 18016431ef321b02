"""A run's output folder: which files are hetsim's, checked before any compute, written
atomically.

A run writes its results into one folder (``--out``). Two runs never share one: a folder
that holds an earlier run's files is refused, unless the caller asks to replace them
(``force``, which first deletes hetsim's files and nothing else) or continues that run
(``resume`` from a checkpoint in the folder). Every file is written under a temporary
name and renamed into place, so a reader, a crash or a second Ctrl-C never sees half a
file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import OutputError

#: The files a run may leave in its folder, and what each holds.
RESULT_FILES = {
    "summary.json": "the run's summary",
    "timeline.json": "what every thread did",
    "state.npz": "the final state (resume from it)",
    "checkpoint.npz": "the last periodic checkpoint",
    "failed_state.npz": "the state that failed the check",
    "events.jsonl": "the streamed event record",
    "trace.json": "the Chrome trace (Perfetto)",
}


def hetsim_files(out: Path) -> list[Path]:
    """The files of :data:`RESULT_FILES` present in ``out``, in that order."""
    return [out / name for name in RESULT_FILES if (out / name).is_file()]


def prepare_out(
    out: str | Path, force: bool = False, resume: str | Path | None = None, option: str = "--out"
) -> Path:
    """Check that ``out`` can take a new run's results, before anything is computed.

    Creates the folder when it does not exist. A folder holding an earlier run's files
    is refused unless ``force`` (hetsim's files are deleted, other files stay) or
    ``resume`` names a checkpoint inside it (that run goes on; a stale
    ``failed_state.npz`` is removed, the rest is replaced as the run writes).

    Raises:
        OutputError: ``out`` is a file, cannot be created or written, or holds an
            earlier run (the message lists its files and the ways out).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{option} {str(out)!r} is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".hetsim-probe-"):
            pass
    except OSError as exc:
        raise OutputError(f"{option} {str(out)!r} cannot be written: {exc.strerror}") from None
    earlier = hetsim_files(out)
    if not earlier:
        return out
    resuming = resume is not None and Path(resume).resolve().parent == out.resolve()
    if force:
        for path in earlier:
            path.unlink()
    elif resuming:
        assert resume is not None  # resuming implies it
        stale = out / "failed_state.npz"
        if stale.is_file() and stale.resolve() != Path(resume).resolve():
            stale.unlink()
    else:
        names = ", ".join(p.name for p in earlier)
        raise OutputError(
            f"{option} {str(out)!r} holds an earlier run ({names}); choose another folder, "
            "pass --force to replace it, or --resume from its state.npz"
        )
    return out


def atomic_write(path: str | Path, write: Callable[[Path], Any]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``.

    The rename is atomic on POSIX, so ``path`` holds either its old content or the
    complete new one, whatever interrupts the write.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def finite_or_none(value: Any) -> Any:
    """``value`` with every NaN or infinite float replaced by None (JSON's null), through
    dicts, lists and tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON to ``path``, atomically."""
    text = json.dumps(data, indent=2) + "\n"
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def describe_files(out: Path) -> str:
    """One line naming each hetsim file in ``out`` (with the step of each state file)."""
    parts = []
    for path in hetsim_files(out):
        label = path.name
        if path.suffix == ".npz":
            try:
                with np.load(path) as z:
                    label += f" ({int(z['step'])} steps)"
            except Exception:  # a damaged file is still worth naming
                label += " (unreadable)"
        parts.append(label)
    return ", ".join(parts) if parts else "no files"
