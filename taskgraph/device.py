"""OpenCL devices: choosing one, what its memory is, confining PoCL, and its clock.

Choosing (:func:`open_device`): a name given by the caller, else ``HETSIM_DEVICE``, else
pyopencl's ``PYOPENCL_CTX``, else the best device found: a GPU before any other kind,
then the one with the most compute units, then by platform and device name, so that the
choice never depends on the ICD loader's (unspecified) order. A name that matches
nothing is an error that lists what was found; when no platform offers a GPU although
the machine has one (``/dev/nvidia0``, ``/dev/kfd``: a container without the vendor's
ICD file, say), a warning says so before falling back.

Memory (:meth:`Device.facts`): whether the device works on host memory in place
(``CL_DEVICE_HOST_UNIFIED_MEMORY``: PoCL's CPU device, an APU) decides whether a memory
mode can be zero-copy; the SVM capabilities decide the mechanism. On a discrete GPU the
bytes of a ``USE_HOST_PTR`` buffer live in device memory and every map copies them.
:meth:`Device.as_discrete` gives a test double of such a device on PoCL.

On a machine without a GPU the device is PoCL's pthread CPU device. Left alone it runs
every kernel on all cores and fights the CPU workers for them, so :func:`open_device`
confines it (``POCL_MAX_PTHREAD_COUNT``, which PoCL reads once, when it loads).
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from .errors import DeviceError
from .observer import now_ns

POCL_THREADS_ENV = "POCL_MAX_PTHREAD_COUNT"
#: A device name (substring of ``"<platform>: <device>"``) for every hetsim command.
DEVICE_ENV = "HETSIM_DEVICE"
#: pyopencl's own choice: ``"<platform>[:<device>]"``, each an index or a name substring.
PYOPENCL_ENV = "PYOPENCL_CTX"
#: Device files that show a GPU is present even when no OpenCL platform offers it.
GPU_DEVICE_FILES = {"/dev/nvidia0": "an NVIDIA GPU", "/dev/kfd": "an AMD GPU (ROCm)"}
_state = {"platforms_loaded": False}


def confine_pocl(threads: int | None) -> None:
    """Limit PoCL's CPU device to ``threads`` threads; must precede the first device use.

    ``None`` leaves the environment as it is. A user's own ``POCL_MAX_PTHREAD_COUNT``
    is respected.
    """
    if threads is None:
        return
    if threads < 1:
        raise DeviceError(f"pocl_threads must be at least 1, got {threads}")
    if _state["platforms_loaded"]:
        if os.environ.get(POCL_THREADS_ENV) != str(threads):
            warnings.warn(
                f"PoCL is already loaded with {POCL_THREADS_ENV}="
                f"{os.environ.get(POCL_THREADS_ENV)}; pocl_threads={threads} has no effect",
                stacklevel=3,
            )
        return
    os.environ.setdefault(POCL_THREADS_ENV, str(threads))


def _platforms() -> list[Any]:
    try:
        import pyopencl as cl
    except ImportError as exc:  # pragma: no cover - pyopencl is a dependency
        raise DeviceError(f"pyopencl is not installed: {exc}") from exc
    try:
        platforms = cl.get_platforms()
    except cl.Error as exc:
        raise DeviceError(
            "no OpenCL platform found (install a GPU driver's OpenCL ICD, or "
            "'pip install pocl-binary-distribution' for a CPU device); graphs without "
            f"GPU tasks still run without one. OpenCL said: {exc}"
        ) from exc
    finally:
        _state["platforms_loaded"] = True
    return platforms


def _query(obj: Any, attr: str, default: Any = None) -> Any:
    """An OpenCL info query, or ``default`` where the driver refuses it."""
    try:
        return getattr(obj, attr)
    except Exception:  # noqa: BLE001 - a query the device (or its OpenCL version) lacks
        return default


def _type_name(cl_device: Any) -> str:
    import pyopencl as cl

    # pyopencl's stub reads to_string as an enum member
    return cl.device_type.to_string(cl_device.type)  # type: ignore[operator]


def _kind_rank(cl_device: Any) -> int:
    import pyopencl as cl

    if cl_device.type & cl.device_type.GPU:
        return 0
    if cl_device.type & cl.device_type.ACCELERATOR:
        return 1
    return 2


def _ranked(candidates: list[tuple[Any, Any]]) -> list[tuple[Any, Any]]:
    """Candidates best first: GPUs, then most compute units, then names (stable)."""
    return sorted(
        candidates,
        key=lambda pd: (
            _kind_rank(pd[1]),
            -int(_query(pd[1], "max_compute_units", 0)),
            pd[0].name,
            pd[1].name,
        ),
    )


def list_devices() -> list[tuple[str, str, str]]:
    """Every OpenCL device as ``(platform name, device name, device type)``."""
    return [(p.name, d.name, _type_name(d)) for p in _platforms() for d in p.get_devices()]


def _host_unified(cl_device: Any) -> bool:
    import pyopencl as cl

    unified = _query(cl_device, "host_unified_memory")
    if unified is None:  # dropped by the driver: only a CPU device is sure to be unified
        unified = cl_device.type & cl.device_type.CPU
    return bool(unified)


def device_facts(platform: Any, cl_device: Any) -> dict[str, Any]:
    """What hetsim needs to know of one device, as plain data (``hetsim devices``).

    Keys: ``name`` (``"<platform>: <device>"``), ``type``, ``version``, ``driver``,
    ``host_unified_memory`` (the device works on host memory in place),
    ``zero_copy`` (the same, as hetsim's memory modes read it), ``svm`` (``coarse``,
    ``fine_buffer``, ``fine_system``, ``atomics``: the shared-virtual-memory
    capabilities), ``fp64`` (``cl_khr_fp64``), ``compute_units``,
    ``max_work_group_size``, ``global_mem_mib``, ``local_mem_kib``.
    """
    import pyopencl as cl

    unified = _host_unified(cl_device)
    caps = _query(cl_device, "svm_capabilities", 0) or 0
    svm = cl.device_svm_capabilities
    return {
        "name": f"{platform.name}: {cl_device.name}",
        "type": _type_name(cl_device),
        "version": _query(cl_device, "version", ""),
        "driver": _query(cl_device, "driver_version", ""),
        "host_unified_memory": bool(unified),
        "zero_copy": bool(unified),
        "svm": {
            "coarse": bool(caps & svm.COARSE_GRAIN_BUFFER),
            "fine_buffer": bool(caps & svm.FINE_GRAIN_BUFFER),
            "fine_system": bool(caps & svm.FINE_GRAIN_SYSTEM),
            "atomics": bool(caps & svm.ATOMICS),
        },
        "fp64": "cl_khr_fp64" in (_query(cl_device, "extensions", "") or ""),
        "compute_units": int(_query(cl_device, "max_compute_units", 0)),
        "max_work_group_size": int(_query(cl_device, "max_work_group_size", 1)),
        "global_mem_mib": int(_query(cl_device, "global_mem_size", 0)) // 2**20,
        "local_mem_kib": int(_query(cl_device, "local_mem_size", 0)) // 2**10,
    }


def describe_devices() -> list[dict[str, Any]]:
    """:func:`device_facts` of every device, best first (the order :func:`open_device`
    chooses in), each with ``platform`` and ``rank`` (0: the default)."""
    candidates = _ranked([(p, d) for p in _platforms() for d in p.get_devices()])
    out = []
    for rank, (p, d) in enumerate(candidates):
        facts = device_facts(p, d)
        facts["platform"] = p.name
        facts["rank"] = rank
        out.append(facts)
    return out


@dataclass(frozen=True)
class ClockCalibration:
    """One measurement of the offset from the device's profiling clock to ``now_ns``.

    Each sample brackets a tiny command by host times: the command's ``queued`` stamp
    lies inside its enqueue call, its ``end`` stamp between the enqueue and the wait's
    return. Each bracket bounds the offset from both sides, and the offset lies in the
    intersection of every sample's bounds (unbiased by unequal launch and wake-up
    latencies, unlike the middle of one bracket).

    Attributes:
        offset_ns: add to a device timestamp to get host time (the middle of the bounds).
        uncertainty_ns: half the width of the bounds: the true offset is within
            ``offset_ns +- uncertainty_ns`` if the device stamps lie where OpenCL says.
        host_ns: when it was measured (``now_ns``).
        method: ``queued+end`` (both stamps), ``end`` (the queued stamps were
            inconsistent with the brackets, so only the end stamps were used) or
            ``narrowest`` (even those disagreed: the middle of the narrowest bracket).
        samples: commands measured.
    """

    offset_ns: int
    uncertainty_ns: int
    host_ns: int
    method: str
    samples: int

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _intersect(bounds: list[tuple[int, int]]) -> tuple[int, int] | None:
    lo = max(b[0] for b in bounds)
    hi = min(b[1] for b in bounds)
    return (lo, hi) if lo <= hi else None


def estimate_offset(rows: list[tuple[int, int, int, int, int]]) -> tuple[int, int, str]:
    """``(offset_ns, uncertainty_ns, method)`` from samples ``(t0, t1, t2, queued, end)``:
    host times before the enqueue, after it and after the wait, and the command's
    device ``queued`` and ``end`` stamps (see :class:`ClockCalibration`)."""
    end_bounds = [(t0 - end, t2 - end) for t0, _, t2, _, end in rows]
    queued_bounds = [(t0 - q, t1 - q) for t0, t1, _, q, _ in rows]
    for method, bounds in (("queued+end", end_bounds + queued_bounds), ("end", end_bounds)):
        both = _intersect(bounds)
        if both is not None:
            lo, hi = both
            return (lo + hi) // 2, (hi - lo + 1) // 2, method
    lo, hi = min(end_bounds, key=lambda b: b[1] - b[0])
    return (lo + hi) // 2, (hi - lo + 1) // 2, "narrowest"


@dataclass
class Device:
    """An OpenCL context and in-order profiling queue on one device.

    Attributes:
        context, queue, cl_device: the pyopencl objects.
        name: ``"<platform>: <device>"`` (with `` [as a discrete GPU]`` for the double).
        is_gpu: whether the device reports the GPU type.
        is_pocl_cpu: PoCL's CPU device (confined by ``POCL_MAX_PTHREAD_COUNT``).
        pocl_threads: the thread cap in force for PoCL, or None.
        clock_offset_ns: add to a device timestamp to get host ``now_ns`` time.
        clock_uncertainty_ns: how far ``clock_offset_ns`` can be off (ns), from the latest
            calibration (wider on a busy machine).
        clock: the latest :class:`ClockCalibration`.
        emulate_discrete: a test double of a discrete GPU (:meth:`as_discrete`).
        chosen_by: how the device was chosen (``"name"``, ``"HETSIM_DEVICE"``, ...).
    """

    context: Any
    queue: Any
    cl_device: Any
    name: str
    is_gpu: bool
    is_pocl_cpu: bool
    pocl_threads: int | None
    clock_offset_ns: int = 0
    clock_uncertainty_ns: int = 0
    programs: dict[Any, Any] = field(default_factory=dict)
    clock: ClockCalibration | None = None
    emulate_discrete: bool = False
    chosen_by: str = "best"
    platform_name: str = ""

    @property
    def host_unified_memory(self) -> bool:
        """Whether the device works on host memory in place (an APU, PoCL's CPU device),
        so that a mapped ``USE_HOST_PTR`` buffer costs no copy. False on a discrete GPU,
        and on the :meth:`as_discrete` double."""
        if self.emulate_discrete:
            return False
        return _host_unified(self.cl_device)

    @property
    def zero_copy(self) -> bool:
        """Whether a memory mode can share bytes with this device without copying them
        (:attr:`host_unified_memory`)."""
        return self.host_unified_memory

    @property
    def fine_grain_svm(self) -> bool:
        """Whether the device offers fine-grained buffer SVM (OpenCL 2.0): memory that host
        and device both use in place, coherent at each event, with no map or copy
        (an APU's and PoCL's CPU device's memory; not NVIDIA's). On a discrete device
        (AMD ROCm) such memory stays in host memory and kernels read it over the bus."""
        if self.emulate_discrete:
            return False
        import pyopencl as cl

        caps = _query(self.cl_device, "svm_capabilities", 0) or 0
        return bool(caps & cl.device_svm_capabilities.FINE_GRAIN_BUFFER)

    @property
    def fp64(self) -> bool:
        """Whether the device has ``cl_khr_fp64`` (float64 kernels)."""
        return "cl_khr_fp64" in (_query(self.cl_device, "extensions", "") or "")

    @property
    def svm_alignment(self) -> int:
        """Byte alignment to ask of an SVM allocation (the device's base address
        alignment; PoCL refuses more)."""
        return max(int(self.cl_device.mem_base_addr_align) // 8, 16)

    def facts(self) -> dict[str, Any]:
        """:func:`device_facts` as this device presents itself (the double says it has
        no unified memory and no SVM), plus ``emulated_discrete``; timelines keep it in
        ``run.device_memory``."""
        facts = device_facts(_NamedPlatform(self.platform_name), self.cl_device)
        facts["name"] = self.name
        if self.emulate_discrete:
            facts["host_unified_memory"] = facts["zero_copy"] = False
            facts["svm"] = dict.fromkeys(facts["svm"], False)
        facts["emulated_discrete"] = self.emulate_discrete
        return facts

    def as_discrete(self) -> Device:
        """A test double of a discrete GPU on this device (for PoCL's CPU device).

        It shares this device's context, queue and built programs, but says it has no
        host-unified memory and no SVM, and the memory policies give it what a discrete
        GPU gives them: buffers in memory of their own, maps that copy whole handles
        (``MappedPolicy``), so that a missing map or copy shows as a wrong result.
        """
        return dataclasses.replace(
            self, emulate_discrete=True, name=f"{self.name} [as a discrete GPU]"
        )

    def to_host_ns(self, device_ns: int) -> int:
        """A device profiling timestamp on the host clock."""
        return device_ns + self.clock_offset_ns

    def calibrate_clock(self, samples: int = 15) -> ClockCalibration:
        """Measure the device-to-host clock offset (:class:`ClockCalibration`), use it from
        now on, and return it. About 20-50 us a sample on PoCL."""
        import numpy as np
        import pyopencl as cl

        scratch = cl.Buffer(self.context, cl.mem_flags.READ_WRITE, 4)
        pattern = np.zeros(1, dtype=np.int32)
        rows = []
        for _ in range(samples):
            t0 = now_ns()
            ev = cl.enqueue_fill_buffer(self.queue, scratch, pattern, 0, 4)
            t1 = now_ns()
            ev.wait()
            t2 = now_ns()
            rows.append((t0, t1, t2, ev.profile.queued, ev.profile.end))
        offset, uncertainty, method = estimate_offset(rows)
        self.clock = ClockCalibration(int(offset), int(uncertainty), now_ns(), method, samples)
        self.clock_offset_ns = self.clock.offset_ns
        self.clock_uncertainty_ns = self.clock.uncertainty_ns
        return self.clock

    def program(self, key: Any, build: Any) -> Any:
        """The program cached under ``key`` for this context, built by ``build(context)``."""
        if key not in self.programs:
            self.programs[key] = build(self.context)
        return self.programs[key]


@dataclass(frozen=True)
class _NamedPlatform:
    name: str


def _match(candidates, wanted: str, source: str) -> list[tuple[Any, Any]]:
    matches = [(p, d) for p, d in candidates if wanted.lower() in f"{p.name}: {d.name}".lower()]
    if not matches:
        found = "; ".join(f"{p.name}: {d.name}" for p, d in candidates)
        raise DeviceError(f"no OpenCL device matches {source} {wanted!r}; found: {found}")
    return matches


def _pyopencl_choice(candidates, value: str) -> list[tuple[Any, Any]]:
    """Devices chosen by ``PYOPENCL_CTX`` (pyopencl's ``create_some_context`` rules)."""
    platforms: list[Any] = []
    for p, _ in candidates:
        if all(p is not q for q in platforms):
            platforms.append(p)
    parts = value.split(":")

    def pick(items, choice: str, what: str):
        choice = choice.strip()
        if choice.isdigit():
            if int(choice) >= len(items):
                raise DeviceError(
                    f"{PYOPENCL_ENV}={value!r}: there is no {what} {choice} "
                    f"(found {len(items)}: {', '.join(i.name for i in items)})"
                )
            return [items[int(choice)]]
        chosen = [i for i in items if choice.lower() in i.name.lower()]
        if not chosen:
            names = ", ".join(i.name for i in items)
            raise DeviceError(f"{PYOPENCL_ENV}={value!r}: no {what} matches {choice!r} ({names})")
        return chosen

    chosen_platforms = pick(platforms, parts[0], "platform") if parts[0].strip() else platforms
    out = [(p, d) for p, d in candidates if any(p is q for q in chosen_platforms)]
    if len(parts) > 1 and parts[1].strip():
        devices = pick([d for _, d in out], parts[1], "device")
        out = [(p, d) for p, d in out if any(d is e for e in devices)]
    return out


def missing_gpu_note(candidates: list[tuple[Any, Any]] | None = None) -> str | None:
    """A warning (one line) when the machine has a GPU (``/dev/nvidia0``, ``/dev/kfd``)
    that no OpenCL platform offers, else None. ``candidates``: ``(platform, device)``
    pairs, best first (default: every device)."""
    import pyopencl as cl

    if candidates is None:
        candidates = _ranked([(p, d) for p in _platforms() for d in p.get_devices()])
    if not candidates:
        return None
    if any(d.type & cl.device_type.GPU for _, d in candidates):
        return None
    present = [(path, what) for path, what in GPU_DEVICE_FILES.items() if Path(path).exists()]
    if not present:
        return None
    path, what = present[0]
    vendors = os.environ.get("OCL_ICD_VENDORS", "/etc/OpenCL/vendors")
    return (
        f"{what} is present ({path}) but no OpenCL platform offers a GPU (is its ICD "
        f"file missing from {vendors}?); falling back to {candidates[0][0].name}: "
        f"{candidates[0][1].name}"
    )


def open_device(
    name: str | None = None, pocl_threads: int | Literal["auto"] | None = "auto"
) -> Device:
    """Open an OpenCL device: the one named, else the best one (module docstring).

    Args:
        name: case-insensitive substring of ``"<platform>: <device>"``; None reads
            ``HETSIM_DEVICE``, then ``PYOPENCL_CTX``, then chooses the best.
        pocl_threads: thread cap for PoCL's CPU device (see :func:`confine_pocl`); it
            must be set before PoCL first loads in this process. ``"auto"`` keeps a cap
            already in the environment and otherwise sets 1, leaving the other cores to
            the CPU workers; None leaves the environment alone.

    Raises:
        DeviceError: no OpenCL platform, or no device matching the name (the source of
            the name and every device found are named).
    """
    if pocl_threads == "auto":
        pocl_threads = None if POCL_THREADS_ENV in os.environ else 1
    confine_pocl(pocl_threads)
    import pyopencl as cl

    candidates = _ranked([(p, d) for p in _platforms() for d in p.get_devices()])
    if not candidates:
        raise DeviceError("OpenCL platforms exist but offer no device")
    chosen_by = "best"
    if name is not None:
        candidates, chosen_by = _match(candidates, name, "the name"), "name"
    elif os.environ.get(DEVICE_ENV, "").strip():
        wanted = os.environ[DEVICE_ENV].strip()
        candidates, chosen_by = _match(candidates, wanted, DEVICE_ENV), DEVICE_ENV
    elif os.environ.get(PYOPENCL_ENV, "").strip():
        candidates = _pyopencl_choice(candidates, os.environ[PYOPENCL_ENV])
        chosen_by = PYOPENCL_ENV
    else:
        message = missing_gpu_note(candidates)
        if message is not None:
            warnings.warn(message, stacklevel=2)
    platform, dev = candidates[0]
    context = cl.Context([dev])
    queue = cl.CommandQueue(context, properties=cl.command_queue_properties.PROFILING_ENABLE)
    is_pocl_cpu = "portable computing language" in platform.name.lower() and not (
        dev.type & cl.device_type.GPU
    )
    env_threads = os.environ.get(POCL_THREADS_ENV)
    device = Device(
        context=context,
        queue=queue,
        cl_device=dev,
        name=f"{platform.name}: {dev.name}",
        is_gpu=bool(dev.type & cl.device_type.GPU),
        is_pocl_cpu=is_pocl_cpu,
        pocl_threads=int(env_threads) if (is_pocl_cpu and env_threads) else None,
        chosen_by=chosen_by,
        platform_name=platform.name,
    )
    device.calibrate_clock()
    return device
