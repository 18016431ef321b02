"""What the asv benchmark modules share: the device and the suite, imported lazily so
that the modules load without hetsim (and on commits older than the suite)."""

import os
import types


def device():
    """PoCL's CPU device gets every core, as in ``hetsim run``; then the best device."""
    try:
        from taskgraph import confine_pocl, open_device
    except ImportError as exc:  # pragma: no cover - hetsim not installed
        raise NotImplementedError(f"hetsim is not importable: {exc}") from exc
    confine_pocl(os.cpu_count() or 1)
    return open_device(pocl_threads=None)


def suite():
    """The suite's parts the benchmarks call, as one namespace: ``QUICK``, ``Reference``,
    ``scaling_scene`` and the ``bench_<section>`` functions, from ``sim_tasks.bench`` (the
    code ``hetsim bench`` runs), or from ``sim_tasks.benchsuite`` on the commits before
    the suite was split into that package; asv records a commit with neither as skipped."""
    try:
        from sim_tasks.bench import config, reference, scenes
        from sim_tasks.bench.sections import accuracy, paper, recording, scaling
    except ImportError:
        try:
            from sim_tasks import benchsuite as old  # commits before sim_tasks.bench
        except ImportError as exc:
            raise NotImplementedError("this commit has no benchmark suite") from exc
        return old
    return types.SimpleNamespace(
        QUICK=config.QUICK,
        Reference=reference.Reference,
        scaling_scene=scenes.scaling_scene,
        bench_paper=paper.bench_paper,
        bench_recording=recording.bench_recording,
        bench_scaling=scaling.bench_scaling,
        bench_accuracy=accuracy.bench_accuracy,
    )
