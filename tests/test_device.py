import os

import numpy as np
import pytest

from taskgraph import DeviceError, list_devices, open_device
from taskgraph.device import POCL_THREADS_ENV


def test_device_has_profiling_queue_and_name(device):
    import pyopencl as cl

    assert device.queue.properties & cl.command_queue_properties.PROFILING_ENABLE
    assert device.name in {f"{p}: {d}" for p, d, _ in list_devices()}


def test_pocl_cpu_device_is_confined(device):
    if not device.is_pocl_cpu:
        pytest.skip(f"device is {device.name}, not PoCL's CPU device")
    assert device.pocl_threads == int(os.environ[POCL_THREADS_ENV])


def test_open_by_name_and_unknown_name_lists_devices(device):
    again = open_device(name=device.cl_device.name[:6], pocl_threads=None)
    assert again.cl_device.name == device.cl_device.name
    with pytest.raises(DeviceError, match="no OpenCL device matches 'no-such-gpu'; found: "):
        open_device(name="no-such-gpu", pocl_threads=None)


def test_bad_thread_cap():
    with pytest.raises(DeviceError, match="pocl_threads must be at least 1"):
        open_device(pocl_threads=0)


def test_device_times_land_on_the_host_clock(device):
    """A command runs between its enqueue and the wait's return; the calibration puts
    device times on the host clock to within its own stated uncertainty (half its
    narrowest bracket), whatever the machine's load: no fixed slack."""
    import pyopencl as cl

    from taskgraph import now_ns

    prg = cl.Program(device.context, "__kernel void k(__global float* a){a[get_global_id(0)]+=1;}")
    kernel = cl.Kernel(prg.build(), "k")
    buf = cl.Buffer(device.context, cl.mem_flags.READ_WRITE, 4 * 65536)
    kernel.set_args(buf)
    bound = device.clock_uncertainty_ns
    assert bound > 0
    previous_end = None
    for _ in range(5):
        t0 = now_ns()
        ev = cl.enqueue_nd_range_kernel(device.queue, kernel, (65536,), None)
        ev.wait()
        t1 = now_ns()
        start, end = device.to_host_ns(ev.profile.start), device.to_host_ns(ev.profile.end)
        assert t0 - bound <= start <= end <= t1 + bound
        assert end - start == ev.profile.end - ev.profile.start  # a shift, nothing stretched
        assert previous_end is None or start >= previous_end  # one in-order queue
        previous_end = end
    assert np.isfinite(device.clock_offset_ns)
