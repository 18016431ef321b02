"""Where a study's independent runs go: in this process, or one Dask task each.

A study (the settings of a sweep, the scenes of a batch, the configurations of a bench
matrix) is a list of independent runs, each a picklable function of its arguments.
:func:`open_pool` chooses where they run:

- neither ``workers`` nor ``cluster``: :class:`InProcessPool`, one after the other in
  this process, as before (nothing imports Dask);
- ``workers=N`` (``cluster`` None or ``"local"``): a ``distributed.LocalCluster`` of N
  single-threaded worker processes; each process's PoCL, numba and OpenMP threads are
  confined to its share of the cores (:func:`thread_env`), set in its environment when
  it starts, before either library loads;
- ``cluster="tcp://HOST:PORT"``: the Dask scheduler there and its workers (started with
  ``dask scheduler`` and ``dask worker``, hetsim installed on each: docs/scale-out.md).

Every run returns a :class:`RunOutcome`: its value, or the one-line error it failed
with (a failing run never stops the others), and the machine it ran on with the load
there and how many runs shared its cores. Dask runs a task again on another worker when
the worker running it dies, so a study loses no run to a dead worker; each outcome
reaches the caller once, as it completes (:meth:`DaskPool.run`), so a study can write
each result to disk at once and keep it when the client is interrupted.
"""

from __future__ import annotations

import functools
import os
import socket
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from taskgraph import HetsimError, RunFailure

from ..errors import OptionError

#: What ``pip`` needs for the cluster options.
INSTALL_HINT = "pip install hetsim[dask]"


@dataclass
class RunOutcome:
    """One run of a study: ``value`` when it succeeded, else ``error`` (one line naming
    the error class and its message); ``machine`` (:func:`run_machine`) and ``wall_s``
    say where and how long it ran."""

    key: str
    value: Any = None
    error: str | None = None
    machine: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    #: the exception a failed run raised, where it survives pickling (else None)
    exception: BaseException | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def run_machine(sharing: int | None = None) -> dict[str, Any]:
    """The machine a run is on: host name, cores, the 1-minute load average, the
    process, its thread caps, and ``runs_sharing_cores`` (the runs this process's
    cluster puts on the host at once; 1 in process)."""
    from ..bench.environment import cpu_model

    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        load = None
    return {
        "host": socket.gethostname(),
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "loadavg_1min": load,
        "pid": os.getpid(),
        "pocl_threads": os.environ.get("POCL_MAX_PTHREAD_COUNT"),
        "numba_threads": os.environ.get("NUMBA_NUM_THREADS"),
        "runs_sharing_cores": int(os.environ.get(SHARING_ENV, sharing or 1)),
    }


#: Set in each local worker's environment: how many workers share the host's cores.
SHARING_ENV = "HETSIM_RUNS_SHARING_CORES"


def one_line(exc: BaseException) -> str:
    """``ErrorClass: message`` on one line (a hetsim error's message is one already)."""
    text = " ".join(str(exc).split()) or repr(exc)
    return f"{type(exc).__name__}: {text}"


def call_run(fn: Callable[..., Any], key: str, args: tuple, kwargs: dict) -> RunOutcome:
    """Run ``fn(*args, **kwargs)`` and wrap what it gave (or how it failed) with the
    machine; runs where the run runs (a Dask worker, or this process). A hetsim error is
    its one-line message; any other exception adds the place it was raised."""
    t0 = time.perf_counter()
    caught: BaseException | None = None
    try:
        value = fn(*args, **kwargs)
        error = None
    except HetsimError as exc:
        value, error, caught = None, one_line(exc), exc
    except Exception as exc:  # noqa: BLE001 - a failing run is reported, the others go on
        where = traceback.extract_tb(exc.__traceback__)[-1]
        value, caught = None, exc
        error = f"{one_line(exc)} (at {os.path.basename(where.filename)}:{where.lineno})"
    if caught is not None:
        caught = _portable(caught)
    return RunOutcome(key, value, error, run_machine(), time.perf_counter() - t0, caught)


def _portable(exc: BaseException) -> BaseException | None:
    """``exc`` without its traceback when it survives a pickle round trip (it goes back
    to the client), else None."""
    import pickle

    exc = exc.with_traceback(None)
    try:
        again = pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001 - an exception class that does not pickle
        return None
    return exc if type(again) is type(exc) and str(again) == str(exc) else None


class StudyRunFailed(RunFailure):
    """A run of a study failed with an error that could not travel back as itself."""


def raise_failure(outcome: RunOutcome) -> None:
    """Raise the exception ``outcome``'s run failed with (a :class:`StudyRunFailed`
    naming the run and its one-line error when the exception itself did not travel)."""
    if outcome.exception is not None:
        raise outcome.exception
    raise StudyRunFailed(f"run {outcome.key!r} failed: {outcome.error}")


def pocl_threads_here() -> int | None:
    """PoCL's thread cap from this process's environment (a local worker's share of the
    cores, or the user's own), None when unset: what a run here passes as
    ``pocl_threads`` so that it asks for the cap PoCL already has."""
    value = os.environ.get("POCL_MAX_PTHREAD_COUNT", "")
    return int(value) if value.isdigit() and int(value) > 0 else None


@functools.cache
def worker_device() -> Any:
    """The OpenCL device of this process, opened once (:func:`taskgraph.open_device`):
    runs on a worker share it, and with it the programs it has built."""
    from taskgraph import open_device

    return open_device()


def with_worker_device(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args, device=worker_device())``: a run on a worker, on its one device."""
    return fn(*args, device=worker_device())


@dataclass(frozen=True)
class Run:
    """One independent run of a study: ``fn(*args, **kwargs)``, named ``key`` (unique
    within the study; Dask's task key is derived from it)."""

    key: str
    fn: Callable[..., Any]
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)


class InProcessPool:
    """The runs one after the other in this process (no Dask)."""

    address: str | None = None
    dashboard: str | None = None
    workers = 1

    def describe(self) -> str:
        return "in this process"

    def run(self, runs: Sequence[Run], progress: Any = None) -> Iterator[RunOutcome]:
        """Each run's outcome, in order, as it completes."""
        for r in runs:
            if progress is not None:
                progress.started(r.key)
            outcome = call_run(r.fn, r.key, r.args, r.kwargs)
            if progress is not None:
                progress.finished(outcome)
            yield outcome

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def thread_env(workers: int, cores: int | None = None) -> dict[str, str]:
    """The environment of each of ``workers`` local worker processes: PoCL's, numba's
    and OpenMP's thread counts set to the process's share of ``cores`` (default: this
    machine's), at least 1."""
    cores = cores or os.cpu_count() or 1
    share = str(max(1, cores // workers))
    return {
        "POCL_MAX_PTHREAD_COUNT": share,
        "NUMBA_NUM_THREADS": share,
        "OMP_NUM_THREADS": share,
        SHARING_ENV: str(workers),
    }


def _distributed():
    try:
        import distributed
    except ImportError:
        raise OptionError(
            f"--workers and --cluster need Dask distributed, which is not installed: {INSTALL_HINT}"
        ) from None
    return distributed


class DaskPool:
    """The runs as Dask tasks on a local cluster (``workers``) or at ``address``."""

    def __init__(self, workers: int | None = None, address: str | None = None):
        distributed = _distributed()
        self.cluster = None
        if address is None:
            assert workers is not None
            self.cluster = distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                env=thread_env(workers),
                dashboard_address=":0",  # any free port: several clusters may run here
                silence_logs=50,  # CRITICAL only: worker restarts are reported per run
            )
            self.client = distributed.Client(self.cluster)
        else:
            try:
                self.client = distributed.Client(address, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise OptionError(
                    f"--cluster {address!r}: no Dask scheduler answers there ({exc})"
                ) from None
        self.address = self.client.scheduler.address
        self.dashboard = self.client.dashboard_link if _has_bokeh() or address else None
        self.workers = len(self.client.scheduler_info().get("workers", {}))

    def describe(self) -> str:
        kind = "local Dask cluster" if self.cluster is not None else "Dask cluster"
        text = f"{kind} at {self.address}, {self.workers} workers"
        if self.dashboard:
            text += f"; dashboard {self.dashboard}"
        return text

    def worker_pids(self) -> dict[str, int]:
        """Each worker's address and process id."""
        return self.client.run(os.getpid)

    def run(self, runs: Sequence[Run], progress: Any = None) -> Iterator[RunOutcome]:
        """Submit every run (pure=False: a run's key is its own, never merged) and yield
        each outcome once, as it completes, in completion order. A run whose worker died
        is run again on another (Dask's ``allowed-failures``); a run that its workers
        kept killing is reported with the error Dask gave up with."""
        distributed = _distributed()
        keys = [r.key for r in runs]
        if len(set(keys)) != len(keys):
            raise OptionError(f"two runs of one study share a name: {sorted(keys)}")
        token = f"{os.getpid()}-{time.monotonic_ns()}"
        futures = {}
        for r in runs:
            fut = self.client.submit(
                call_run, r.fn, r.key, r.args, r.kwargs, key=f"hetsim-{r.key}-{token}", pure=False
            )
            futures[fut] = r.key
            if progress is not None:
                progress.started(r.key)
        try:
            for fut in distributed.as_completed(list(futures)):
                key = futures[fut]
                try:
                    outcome = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after retries
                    outcome = RunOutcome(key, None, one_line(exc), {})
                if progress is not None:
                    progress.finished(outcome)
                yield outcome
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _has_bokeh() -> bool:
    """The dashboard needs bokeh; without it Dask serves none (and would warn)."""
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def open_pool(workers: int | None = None, cluster: str | None = None):
    """:class:`InProcessPool` without either option; a local :class:`DaskPool` of
    ``workers`` processes (``cluster`` None or ``"local"``; ``"local"`` alone: one per
    core); a :class:`DaskPool` on the scheduler at ``cluster`` (``tcp://HOST:PORT``).

    Raises:
        OptionError: ``workers`` with a scheduler address, an address that is not
            ``local`` nor a URL, or Dask not installed (naming ``pip install hetsim[dask]``).
    """
    if cluster is None and workers is None:
        return InProcessPool()
    if cluster is None or cluster == "local":
        return DaskPool(workers=workers or os.cpu_count() or 1)
    if "://" not in cluster:
        raise OptionError(
            f"--cluster {cluster!r}: expected 'local' or a scheduler address tcp://HOST:PORT"
        )
    if workers is not None:
        raise OptionError(
            f"--workers {workers} starts a local cluster; it cannot go with --cluster "
            f"{cluster!r} (that cluster's workers are started with 'dask worker')"
        )
    return DaskPool(address=cluster)


class StudyProgress:
    """Runs done, failed and running, drawn as one line on a terminal (or printed as a
    line per finished run with ``lines``); the pool calls :meth:`started` and
    :meth:`finished`."""

    def __init__(self, total: int, label: str = "runs", stream: Any = None, lines: bool = False):
        import sys

        self.total, self.label, self.lines = total, label, lines
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.running: set[str] = set()
        self.done = self.failed = 0

    def started(self, key: str) -> None:
        self.running.add(key)
        self._draw()

    def finished(self, outcome: RunOutcome) -> None:
        self.running.discard(outcome.key)
        self.done += 1
        self.failed += not outcome.ok
        if self.lines and not self.tty:
            what = "ok" if outcome.ok else f"FAILED: {outcome.error}"
            host = outcome.machine.get("host", "?")
            self.stream.write(
                f"[{self.done}/{self.total}] {outcome.key} on {host}, "
                f"{outcome.wall_s:.1f} s: {what}\n"
            )
            self.stream.flush()
        self._draw()

    def _draw(self) -> None:
        if not self.tty:
            return
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        self.stream.write(
            f"\r{self.label} [{'#' * filled}{' ' * (width - filled)}] {self.done}/{self.total} "
            f"done, {self.failed} failed, {len(self.running) if self.done < self.total else 0} "
            "running "
        )
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def by_machine(outcomes: Iterable[RunOutcome]) -> dict[str, list[RunOutcome]]:
    """Outcomes grouped by the machine they ran on (host, CPU model, cores, runs sharing
    the cores): timings are compared only within a group."""
    groups: dict[str, list[RunOutcome]] = {}
    for o in outcomes:
        m = o.machine
        name = (
            f"{m.get('host', '?')} ({m.get('cpu_model', '?')}, {m.get('cores', '?')} cores, "
            f"{m.get('runs_sharing_cores', '?')} runs sharing them)"
        )
        groups.setdefault(name, []).append(o)
    return groups
