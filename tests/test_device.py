"""Opening devices: by name, by environment, best first; their memory facts; the clock."""

import os
import warnings

import numpy as np
import pytest

from taskgraph import DeviceError, describe_devices, list_devices, now_ns, open_device
from taskgraph import device as device_module
from taskgraph.device import DEVICE_ENV, POCL_THREADS_ENV, PYOPENCL_ENV, estimate_offset

pytest_plugins = ["devices"]  # any_device
pytestmark = pytest.mark.timeout(60)


def test_device_has_profiling_queue_and_name(any_device):
    import pyopencl as cl

    assert any_device.queue.properties & cl.command_queue_properties.PROFILING_ENABLE
    assert any_device.name in {f"{p}: {d}" for p, d, _ in list_devices()}


def test_pocl_cpu_device_is_confined(device):
    if not device.is_pocl_cpu:
        pytest.skip(f"device is {device.name}, not PoCL's CPU device")
    assert device.pocl_threads == int(os.environ[POCL_THREADS_ENV])


def test_facts_say_what_the_memory_is(any_device):
    facts = any_device.facts()
    assert facts["name"] == any_device.name
    assert set(facts["svm"]) == {"coarse", "fine_buffer", "fine_system", "atomics"}
    assert facts["zero_copy"] == facts["host_unified_memory"] == any_device.zero_copy
    assert facts["fp64"] == any_device.fp64 and facts["compute_units"] >= 1
    assert facts["emulated_discrete"] is False
    if any_device.is_pocl_cpu:  # a CPU device works on host memory in place
        assert any_device.zero_copy and facts["svm"]["fine_buffer"]


def test_the_discrete_double_says_it_has_neither_unified_memory_nor_svm(device):
    double = device.as_discrete()
    assert not double.zero_copy and not double.fine_grain_svm
    assert double.facts()["emulated_discrete"] and not double.facts()["svm"]["coarse"]
    assert double.name.endswith("[as a discrete GPU]") and double.queue is device.queue
    assert device.zero_copy == device.facts()["zero_copy"]  # the original is unchanged


def test_describe_devices_ranks_the_default_first(any_device, monkeypatch):
    monkeypatch.delenv(DEVICE_ENV, raising=False)
    monkeypatch.delenv(PYOPENCL_ENV, raising=False)
    described = describe_devices()
    assert [d["rank"] for d in described] == list(range(len(described)))
    assert any(d["name"] == any_device.name for d in described)
    default = open_device(pocl_threads=None)
    assert default.name == described[0]["name"] and default.chosen_by == "best"


def test_open_by_name_and_unknown_name_lists_devices(any_device):
    again = open_device(name=any_device.cl_device.name[:6], pocl_threads=None)
    assert again.cl_device.name == any_device.cl_device.name and again.chosen_by == "name"
    with pytest.raises(DeviceError, match="no OpenCL device matches the name 'no-such-gpu'; found"):
        open_device(name="no-such-gpu", pocl_threads=None)


def test_hetsim_device_and_pyopencl_ctx_choose(any_device, monkeypatch):
    monkeypatch.setenv(DEVICE_ENV, any_device.cl_device.name)
    assert open_device(pocl_threads=None).chosen_by == DEVICE_ENV
    assert open_device(name=any_device.name, pocl_threads=None).chosen_by == "name"  # wins
    monkeypatch.setenv(DEVICE_ENV, "no-such-gpu")
    with pytest.raises(DeviceError, match="matches HETSIM_DEVICE 'no-such-gpu'; found: "):
        open_device(pocl_threads=None)
    monkeypatch.delenv(DEVICE_ENV)
    platform = any_device.platform_name
    for value in ("0", "0:0", f"{platform[:8].lower()}:0"):
        first = describe_devices()  # PYOPENCL_CTX counts platforms in the loader's order
        monkeypatch.setenv(PYOPENCL_ENV, value)
        chosen = open_device(pocl_threads=None)
        assert chosen.chosen_by == PYOPENCL_ENV and chosen.name in {d["name"] for d in first}
    monkeypatch.setenv(PYOPENCL_ENV, "9:0")
    with pytest.raises(DeviceError, match=r"PYOPENCL_CTX='9:0': there is no platform 9"):
        open_device(pocl_threads=None)
    monkeypatch.setenv(PYOPENCL_ENV, "0:nothing-like-it")
    with pytest.raises(DeviceError, match="no device matches 'nothing-like-it'"):
        open_device(pocl_threads=None)


class _FakeDevice:
    def __init__(self, name, kind, units):
        import pyopencl as cl

        self.name = name
        self.type = {"gpu": cl.device_type.GPU, "cpu": cl.device_type.CPU}[kind]
        self.max_compute_units = units


class _FakePlatform:
    def __init__(self, name):
        self.name = name


def test_the_best_device_is_a_gpu_then_the_most_compute_units_then_by_name():
    cpu = (_FakePlatform("PoCL"), _FakeDevice("cpu", "cpu", 64))
    small = (_FakePlatform("NVIDIA CUDA"), _FakeDevice("B small", "gpu", 20))
    big = (_FakePlatform("NVIDIA CUDA"), _FakeDevice("Z big", "gpu", 132))
    twin = (_FakePlatform("NVIDIA CUDA"), _FakeDevice("A big", "gpu", 132))
    for order in ([cpu, small, big, twin], [twin, big, small, cpu], [small, cpu, twin, big]):
        assert device_module._ranked(order) == [twin, big, small, cpu]


def test_a_gpu_no_platform_offers_is_warned_about(monkeypatch, tmp_path):
    fake = tmp_path / "nvidia0"
    fake.touch()
    monkeypatch.setattr(device_module, "GPU_DEVICE_FILES", {str(fake): "an NVIDIA GPU"})
    monkeypatch.delenv(DEVICE_ENV, raising=False)
    monkeypatch.delenv(PYOPENCL_ENV, raising=False)
    candidates = device_module._ranked(
        [(p, d) for p in device_module._platforms() for d in p.get_devices()]
    )
    message = device_module.missing_gpu_note(candidates)
    import pyopencl as cl

    if any(d.type & cl.device_type.GPU for _, d in candidates):
        assert message is None  # a GPU platform is there: nothing to warn about
        return
    assert "an NVIDIA GPU is present" in message and "ICD file" in message
    assert "falling back to" in message
    with pytest.warns(UserWarning, match="an NVIDIA GPU is present"):
        open_device(pocl_threads=None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        open_device(name=candidates[0][1].name, pocl_threads=None)  # named: no warning


def test_bad_thread_cap():
    with pytest.raises(DeviceError, match="pocl_threads must be at least 1"):
        open_device(pocl_threads=0)


# -- the clock ---------------------------------------------------------------------------------
def test_offset_estimate_intersects_the_brackets_and_falls_back():
    offset = 1_000_000

    def row(t0, enq_us, run_at_us, wake_us):
        t1 = t0 + enq_us * 1000
        end = t0 + run_at_us * 1000
        return (t0, t1, end + wake_us * 1000, t0 + 1000 - offset, end - offset)

    # unequal launch and wake-up latencies, which bias the middle of one bracket
    rows = [row(10_000 * i, 5, 6 + i % 3, 40 - i) for i in range(10)]
    est, unc, method = estimate_offset(rows)
    assert method == "queued+end" and abs(est - offset) <= unc <= 3_000
    narrowest = min(rows, key=lambda r: r[2] - r[0])
    assert abs((narrowest[0] + narrowest[2]) // 2 - narrowest[4] - offset) > 10_000
    # queued stamps taken outside the enqueue call: only the end brackets count
    late = [(t0, t1, t2, q + 50_000, e) for t0, t1, t2, q, e in rows]
    est, unc, method = estimate_offset(late)
    assert method == "end" and abs(est - offset) <= unc
    # brackets that cannot all hold (a clock that jumped): the narrowest one's middle
    jumped = rows[:5] + [(t0, t1, t2, q, e + 10**7) for t0, t1, t2, q, e in rows[5:]]
    assert estimate_offset(jumped)[2] == "narrowest"


def test_device_times_land_on_the_host_clock(any_device):
    """A command runs between its enqueue and the wait's return; the calibration puts
    device times on the host clock to within its own stated uncertainty, whatever the
    machine's load."""
    import pyopencl as cl

    device = any_device
    prg = cl.Program(device.context, "__kernel void k(__global float* a){a[get_global_id(0)]+=1;}")
    kernel = cl.Kernel(prg.build(), "k")
    buf = cl.Buffer(device.context, cl.mem_flags.READ_WRITE, 4 * 65536)
    kernel.set_args(buf)
    calibration = device.calibrate_clock()
    assert calibration.method in ("queued+end", "end", "narrowest")
    assert calibration.uncertainty_ns >= 0  # how wide depends on the load: not checked
    assert device.clock is calibration and device.clock_offset_ns == calibration.offset_ns
    previous_end = None
    for _ in range(5):
        t0 = now_ns()
        ev = cl.enqueue_nd_range_kernel(device.queue, kernel, (65536,), None)
        ev.wait()
        t1 = now_ns()
        start, end = device.to_host_ns(ev.profile.start), device.to_host_ns(ev.profile.end)
        slack = calibration.uncertainty_ns + 50_000  # the calibration's own bound, and drift
        assert t0 - slack <= start <= end <= t1 + slack
        assert end - start == ev.profile.end - ev.profile.start  # a shift, nothing stretched
        assert previous_end is None or start >= previous_end  # one in-order queue
        previous_end = end
    assert np.isfinite(device.clock_offset_ns)


def test_the_control_thread_flushes_after_each_gpu_task_that_enqueued(device):
    """A driver that batches submissions may not start enqueued work until a flush: the
    control thread flushes once after each GPU task whose function returned events."""
    import dataclasses

    import pyopencl as cl

    from taskgraph import DataStore, TaskGraph, ThreadedExecutor

    class CountingQueue:
        def __init__(self, queue):
            self.queue, self.flushes = queue, 0

        def flush(self):
            self.flushes += 1
            self.queue.flush()

        def __getattr__(self, name):
            return getattr(self.queue, name)

    counting = CountingQueue(device.queue)
    wrapped = dataclasses.replace(device, queue=counting)
    scratch = cl.Buffer(device.context, cl.mem_flags.READ_WRITE, 4)

    def fill(ctx):
        return cl.enqueue_fill_buffer(device.queue, scratch, np.int32(1), 0, 4)

    g = TaskGraph("flush")
    g.add_task("a", fill, "gpu", writes=["x"])
    g.add_task("b", fill, "gpu", reads=["x"], writes=["x"])
    g.add_task("c", lambda ctx: None, "cpu", reads=["x"])
    ThreadedExecutor(1, wrapped).run(g, DataStore({"x": np.zeros(1)}), 3)
    assert counting.flushes == 2 * 3  # one after each GPU task, every step
