"""OpenCL devices: choosing one, confining PoCL's CPU device, and its clock.

On a machine without a GPU the device is PoCL's pthread CPU device. Left alone it runs
every kernel on all cores and fights the CPU workers for them, so :func:`open_device`
confines it (``POCL_MAX_PTHREAD_COUNT``, which PoCL reads once, when it loads).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import Any, Literal

from .errors import DeviceError
from .observer import now_ns

POCL_THREADS_ENV = "POCL_MAX_PTHREAD_COUNT"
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


def list_devices() -> list[tuple[str, str, str]]:
    """Every OpenCL device as ``(platform name, device name, device type)``."""
    import pyopencl as cl

    return [
        # pyopencl's stub reads to_string as an enum member
        (p.name, d.name, cl.device_type.to_string(d.type))  # type: ignore[operator]
        for p in _platforms()
        for d in p.get_devices()
    ]


@dataclass
class Device:
    """An OpenCL context and in-order profiling queue on one device.

    Attributes:
        context, queue, cl_device: the pyopencl objects.
        name: ``"<platform>: <device>"``.
        is_gpu: whether the device reports the GPU type.
        is_pocl_cpu: PoCL's CPU device (confined by ``POCL_MAX_PTHREAD_COUNT``).
        pocl_threads: the thread cap in force for PoCL, or None.
        clock_offset_ns: add to a device timestamp to get host ``now_ns`` time.
        clock_uncertainty_ns: how far ``clock_offset_ns`` can be off (ns): half the
            narrowest host bracket of the calibration (wider on a busy machine).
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

    @property
    def fine_grain_svm(self) -> bool:
        """Whether the device offers fine-grained buffer SVM (OpenCL 2.0): memory that host
        and device both use in place, coherent at each event, with no map or copy
        (an APU's and PoCL's CPU device's memory; not NVIDIA's)."""
        import pyopencl as cl

        try:
            caps = self.cl_device.svm_capabilities
        except (cl.LogicError, cl.RuntimeError, AttributeError):  # an OpenCL 1.x device
            return False
        return bool(caps & cl.device_svm_capabilities.FINE_GRAIN_BUFFER)

    @property
    def svm_alignment(self) -> int:
        """Byte alignment to ask of an SVM allocation (the device's base address
        alignment; PoCL refuses more)."""
        return max(int(self.cl_device.mem_base_addr_align) // 8, 16)

    def to_host_ns(self, device_ns: int) -> int:
        """A device profiling timestamp on the host clock."""
        return device_ns + self.clock_offset_ns

    def calibrate_clock(self, samples: int = 7) -> int:
        """Measure the device-to-host clock offset; keeps the tightest of ``samples`` tries.

        A tiny command is bracketed by host timestamps; its device end time lies inside
        the bracket, so the narrowest bracket bounds the offset best.
        """
        import numpy as np
        import pyopencl as cl

        scratch = cl.Buffer(self.context, cl.mem_flags.READ_WRITE, 4)
        pattern = np.zeros(1, dtype=np.int32)
        best = None
        for _ in range(samples):
            t0 = now_ns()
            ev = cl.enqueue_fill_buffer(self.queue, scratch, pattern, 0, 4)
            ev.wait()
            t1 = now_ns()
            width = t1 - t0
            if best is None or width < best[0]:
                best = (width, (t0 + t1) // 2 - ev.profile.end)
        assert best is not None, "calibrate_clock needs samples >= 1"
        self.clock_offset_ns = int(best[1])
        self.clock_uncertainty_ns = int(best[0]) // 2 + 1  # + 1: the midpoint is floored
        return self.clock_offset_ns

    def program(self, key: Any, build: Any) -> Any:
        """The program cached under ``key`` for this context, built by ``build(context)``."""
        if key not in self.programs:
            self.programs[key] = build(self.context)
        return self.programs[key]


def open_device(
    name: str | None = None, pocl_threads: int | Literal["auto"] | None = "auto"
) -> Device:
    """Open the best OpenCL device, or the first whose platform or device name has ``name``.

    "Best" is a GPU when there is one, else any other device (PoCL's CPU device here).

    Args:
        name: case-insensitive substring of ``"<platform>: <device>"``; None chooses.
        pocl_threads: thread cap for PoCL's CPU device (see :func:`confine_pocl`); it
            must be set before PoCL first loads in this process. ``"auto"`` keeps a cap
            already in the environment and otherwise sets 1, leaving the other cores to
            the CPU workers; None leaves the environment alone.

    Raises:
        DeviceError: no OpenCL platform, or no device matching ``name``.
    """
    if pocl_threads == "auto":
        pocl_threads = None if POCL_THREADS_ENV in os.environ else 1
    confine_pocl(pocl_threads)
    import pyopencl as cl

    candidates = [(p, d) for p in _platforms() for d in p.get_devices()]
    if not candidates:
        raise DeviceError("OpenCL platforms exist but offer no device")
    if name is not None:
        wanted = name.lower()
        matches = [(p, d) for p, d in candidates if wanted in f"{p.name}: {d.name}".lower()]
        if not matches:
            found = "; ".join(f"{p.name}: {d.name}" for p, d in candidates)
            raise DeviceError(f"no OpenCL device matches {name!r}; found: {found}")
        candidates = matches
    candidates.sort(key=lambda pd: 0 if pd[1].type & cl.device_type.GPU else 1)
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
    )
    device.calibrate_clock()
    return device
