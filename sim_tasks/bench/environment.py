"""The facts that go with a result: the machine (:func:`machine_info`), the installed
packages (:func:`package_versions`), the git checkout (:func:`git_info`) and the other
processes' load while a section ran (:class:`LoadMeter`)."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else :func:`platform.processor`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(device: Any = None) -> dict[str, Any]:
    """CPU model, cores, OS, Python, numba threads and the OpenCL device of this run."""
    import numba

    try:
        usable: int | None = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel function has run yet
        layer = numba.config.THREADING_LAYER  # type: ignore[attr-defined]  # set at import
    info = {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "machine": platform.machine(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "numba_threads": numba.get_num_threads(),
        "numba_threading_layer": layer,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "gomp_spincount": os.environ.get("GOMP_SPINCOUNT"),
        "opencl_device": None,
        "opencl_is_gpu": None,
        "pocl_threads": None,
    }
    if device is not None:
        info["opencl_device"] = device.name
        info["opencl_is_gpu"] = device.is_gpu
        info["pocl_threads"] = device.pocl_threads
        try:
            info["opencl_version"] = device.cl_device.version
            info["opencl_driver"] = device.cl_device.driver_version
        except Exception:  # noqa: BLE001 - a device without these queries
            pass
    return info


PACKAGES = (
    "hetsim",
    "numpy",
    "numba",
    "llvmlite",
    "pyopencl",
    "pocl-binary-distribution",
    "networkx",
    "plotly",
)


def package_versions() -> dict[str, str | None]:
    """Installed versions of Python and the packages a result depends on (None: absent)."""
    from importlib import metadata

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_info(root: Path = REPO_ROOT) -> dict[str, Any]:
    """``commit``, ``branch`` and ``dirty`` (count of changed files) of the checkout at
    ``root``; every value None when it is not a git checkout or git is missing."""

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
            )
        except (OSError, subprocess.TimeoutExpired):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "branch": None, "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {
        "commit": commit,
        "branch": git("rev-parse", "--abbrev-ref", "HEAD"),
        "dirty": len(status.splitlines()) if status is not None else None,
    }


def _cpu_jiffies() -> tuple[int, int] | None:
    """``(busy, steal)`` jiffies of the whole machine from ``/proc/stat`` (None: no such
    file): busy = user + nice + system + irq + softirq."""
    try:
        with open("/proc/stat") as fh:
            fields = fh.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    v = [int(x) for x in fields[1:]] + [0] * 10
    return v[0] + v[1] + v[2] + v[5] + v[6], v[7]


class LoadMeter:
    """CPU time other processes used while a part of the suite ran, in cores.

    ``foreign_cores`` = (machine busy time - this process's CPU time) / wall time;
    ``steal_cores`` = time the hypervisor gave to other guests / wall time. On a quiet
    2-core machine both stay under about 0.05; timings taken at 0.25 or more are suspect.
    """

    def __init__(self):
        self.wall0 = time.perf_counter()
        self.own0 = sum(os.times()[:2])
        self.jiffies0 = _cpu_jiffies()

    def read(self) -> dict[str, float | None]:
        wall = max(time.perf_counter() - self.wall0, 1e-9)
        own = sum(os.times()[:2]) - self.own0
        now = _cpu_jiffies()
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        if now is None or self.jiffies0 is None:
            return {
                "foreign_cores": None,
                "steal_cores": None,
                "loadavg_1min": load,
                "wall_s": wall,
            }
        tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        busy = (now[0] - self.jiffies0[0]) / tick
        steal = (now[1] - self.jiffies0[1]) / tick
        return {
            "foreign_cores": max(0.0, busy - own) / wall,
            "steal_cores": steal / wall,
            "loadavg_1min": load,
            "wall_s": wall,
        }


#: Foreign load (cores) from which a section's timings are flagged as taken on a busy machine.
BUSY_CORES = 0.25
