"""What the asv benchmark modules share: the device and the suite, imported lazily so
that the modules load without hetsim (and on commits older than the suite)."""

import os


def device():
    """PoCL's CPU device gets every core, as in ``hetsim run``; then the best device."""
    try:
        from taskgraph import confine_pocl, open_device
    except ImportError as exc:  # pragma: no cover - hetsim not installed
        raise NotImplementedError(f"hetsim is not importable: {exc}") from exc
    confine_pocl(os.cpu_count() or 1)
    return open_device(pocl_threads=None)


def benchsuite():
    """``sim_tasks.benchsuite``; asv records a commit without it as skipped."""
    try:
        from sim_tasks import benchsuite as module
    except ImportError as exc:
        raise NotImplementedError("this commit has no sim_tasks.benchsuite") from exc
    return module
