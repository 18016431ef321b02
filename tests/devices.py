"""The OpenCL devices the tests run on, as pytest fixtures.

A test module that sets ``pytest_plugins = ["devices"]`` gets these fixtures; a test
that takes ``any_device`` runs once per device found: PoCL's CPU device always, every
GPU the machine offers (one per distinct name). ``any_device_or_double`` adds
``discrete``: the PoCL device posing as a discrete GPU (``Device.as_discrete``, buffers
in memory of their own and maps that copy). ``HETSIM_TEST_DEVICES`` (comma-separated
substrings of device names) keeps only the matching devices, for the GPU check.

What results may differ by on each kind of device: ``devicekinds``.
"""

from __future__ import annotations

import os

os.environ.setdefault("POCL_MAX_PTHREAD_COUNT", "2")

import pytest  # noqa: E402

TEST_DEVICES_ENV = "HETSIM_TEST_DEVICES"


def found_devices() -> list[str]:
    """Names (``"<platform>: <device>"``) of the devices to test on, best first, one per
    distinct name; [] without an OpenCL platform."""
    from taskgraph import DeviceError, describe_devices

    try:
        names = [d["name"] for d in describe_devices()]
    except DeviceError:
        return []
    wanted = [w.strip().lower() for w in os.environ.get(TEST_DEVICES_ENV, "").split(",")]
    wanted = [w for w in wanted if w]
    if wanted:
        names = [n for n in names if any(w in n.lower() for w in wanted)]
    return list(dict.fromkeys(names))


def _label(name: str) -> str:
    device = name.split(": ", 1)[-1]
    return "pocl-cpu" if "portable computing language" in name.lower() else device


DEVICE_NAMES = found_devices()
_opened: dict[str, object] = {}


def open_named(name: str):
    """The device called ``name``, opened once per session."""
    from taskgraph import open_device

    if name not in _opened:
        _opened[name] = open_device(name=name, pocl_threads=None)
    return _opened[name]


@pytest.fixture(scope="session", params=DEVICE_NAMES, ids=[_label(n) for n in DEVICE_NAMES])
def any_device(request):
    """Each OpenCL device found (module docstring)."""
    return open_named(request.param)


@pytest.fixture(
    scope="session",
    params=[*DEVICE_NAMES, "discrete"],
    ids=[*(_label(n) for n in DEVICE_NAMES), "discrete"],
)
def any_device_or_double(request):
    """Each device found, and the discrete-GPU double on the first (PoCL) one."""
    if request.param == "discrete":
        pocl = [n for n in DEVICE_NAMES if "portable computing language" in n.lower()]
        if not pocl:
            pytest.skip("the discrete-GPU double needs PoCL's CPU device")
        return open_named(pocl[0]).as_discrete()
    return open_named(request.param)
