"""Data stores and memory policies: zero-copy where the device says so (and what a map
really costs there), the discrete-GPU double, device-only and pinned handles, modes."""

import numpy as np
import pytest

from taskgraph import (
    CopyPolicy,
    DataStore,
    GraphError,
    MappedPolicy,
    SVMPolicy,
    TaskGraph,
    aligned_copy,
    gpu_only_handles,
    policy_for,
    resolve_mode,
)
from taskgraph.memory import HOST_ALIGNMENT

pytest_plugins = ["devices"]  # any_device, any_device_or_double
pytestmark = pytest.mark.timeout(120)


def test_aligned_copy_is_page_aligned_and_equal():
    a = np.arange(1001, dtype=np.float32).reshape(7, 143)
    b = aligned_copy(a)
    assert b.ctypes.data % HOST_ALIGNMENT == 0
    assert b.flags.c_contiguous and np.array_equal(a, b)


def test_store_names_bad_handles():
    s = DataStore({"x": np.zeros(3)})
    with pytest.raises(GraphError, match="already in the data store"):
        s.add("x", np.zeros(3))
    with pytest.raises(KeyError, match="no handle 'y'"):
        s["y"]
    with pytest.raises(GraphError, match="no device buffer"):
        s.buffer("x")


# -- zero-copy, honestly ---------------------------------------------------------------------
INCREMENT = "__kernel void inc(__global float *x, const int n)"
INCREMENT += "{ const int i = get_global_id(0); if (i < n) x[i] += 1.0f; }"


def _kernel(device, source=INCREMENT, name="inc"):
    import pyopencl as cl

    return cl.Kernel(cl.Program(device.context, source).build(), name)


def _map_device_ns(device, buffer, count, tries=5):
    """The smallest device time of a read map of ``buffer`` (``count`` floats), in ns."""
    import pyopencl as cl

    best = None
    for _ in range(tries):
        mapped, ev = cl.enqueue_map_buffer(
            device.queue, buffer, cl.map_flags.READ, 0, (count,), np.float32, is_blocking=True
        )
        took = ev.profile.end - ev.profile.start
        mapped.base.release(device.queue)
        device.queue.finish()
        best = took if best is None else min(best, took)
    return best


def test_a_device_that_claims_zero_copy_maps_in_place_at_no_cost_per_byte(any_device):
    """Where the device reports host-unified memory (PoCL's CPU device, an APU), a mapped
    USE_HOST_PTR buffer is the host array: a kernel's writes are in the array with no map
    at all, and a map's device time does not grow with the buffer. The bound: mapping
    256 MiB may take at most 0.25 ms more than mapping 4 KiB (a copy would move the bytes
    at well under 1 TB/s, so at least 0.27 ms, and about 25 ms at this machine's 10 GB/s).
    Where the device does not report it, shared mode must be refused."""
    import pyopencl as cl

    device = any_device
    if not device.zero_copy:
        with pytest.raises(GraphError, match="no host-unified memory"):
            policy_for("shared", device)
        assert MappedPolicy(device).zero_copy is False
        return
    small, large = 1024, 64 * 2**20
    s = DataStore({"small": np.zeros(small, np.float32), "large": np.zeros(large, np.float32)})
    s.attach(MappedPolicy(device))
    assert s.policy.zero_copy
    kernel = _kernel(device)
    kernel.set_args(s.buffer("large"), np.int32(large))
    cl.enqueue_nd_range_kernel(device.queue, kernel, (large,), None).wait()
    assert s["large"][0] == 1.0 and s["large"][-1] == 1.0  # visible without any map
    grown = _map_device_ns(device, s.buffer("large"), large)
    base = _map_device_ns(device, s.buffer("small"), small)
    assert grown < base + 250_000, (grown, base)


def test_the_discrete_double_copies_so_an_unmapped_read_is_stale(any_device_or_double):
    """On the double (and on a GPU) the host array is not what the kernel wrote until it
    is mapped; DataStore.read maps it and the map stays while the array is read."""
    import pyopencl as cl

    device = any_device_or_double
    if device.zero_copy:
        pytest.skip(f"{device.name} has zero-copy memory: nothing can be stale")
    s = DataStore({"x": np.zeros(1000, np.float32)})
    s.attach(MappedPolicy(device))
    assert not s.policy.zero_copy
    kernel = _kernel(device)
    kernel.set_args(s.buffer("x"), np.int32(1000))
    cl.enqueue_nd_range_kernel(device.queue, kernel, (1000,), None).wait()
    if getattr(device, "emulate_discrete", False):
        assert (s["x"] == 0).all()  # stale: the double keeps device memory apart
    assert (s.read("x") == 1).all()
    assert "x" in s.policy._maps  # read while mapped
    s.write("x", 5.0)  # unmaps, maps for writing, writes, unmaps: the device sees it
    out = np.empty(1000, np.float32)
    cl.enqueue_copy(device.queue, out, s.buffer("x"), is_blocking=True)
    assert (out == 5).all()


def test_a_map_that_returns_other_memory_is_refused(any_device):
    """MappedPolicy checks that a map returns the store's own array: a driver that maps a
    buffer elsewhere would leave CPU tasks reading a stale array."""
    import pyopencl as cl

    class Elsewhere(MappedPolicy):
        def make_buffer(self, array):  # memory the device allocates: maps return it
            return cl.Buffer(self.device.context, cl.mem_flags.READ_WRITE, array.nbytes)

    if any_device.emulate_discrete:
        pytest.skip("the double copies instead of mapping")
    s = DataStore({"x": np.zeros(256, np.float32)})
    s.attach(Elsewhere(any_device))
    with pytest.raises(GraphError, match="'x'.*returned memory other than its host array"):
        s.read("x")


# -- device-only and pinned handles ------------------------------------------------------------
def _policies(device):
    out = [CopyPolicy, MappedPolicy]
    if device.fine_grain_svm:
        out.append(SVMPolicy)
    return out


def test_device_only_handles_get_a_plain_buffer_under_every_policy(any_device_or_double):
    import pyopencl as cl

    device = any_device_or_double
    for policy_cls in _policies(device):
        s = DataStore({"scratch": np.arange(64, dtype=np.float32), "x": np.ones(8)})
        s.attach(policy_cls(device), device_only=["scratch"])
        buf = s.buffer("scratch")
        assert isinstance(buf, cl.Buffer), policy_cls
        assert not buf.flags & (cl.mem_flags.USE_HOST_PTR | cl.mem_flags.ALLOC_HOST_PTR)
        kernel = _kernel(device)
        kernel.set_args(buf, np.int32(64))
        cl.enqueue_nd_range_kernel(device.queue, kernel, (64,), None).wait()
        assert np.array_equal(s.read("scratch"), np.arange(64) + 1), policy_cls  # copied down
        s.write("scratch", 0.0)
        out = np.empty(64, np.float32)
        cl.enqueue_copy(device.queue, out, buf, is_blocking=True)
        assert (out == 0).all(), policy_cls  # and up


def test_a_plan_refuses_a_cpu_task_on_a_device_only_handle(any_device):
    g = TaskGraph("g")
    g.add_task("k", lambda ctx: None, "gpu", writes=["scratch"])
    g.add_task("c", lambda ctx: None, "cpu", reads=["scratch"])
    s = DataStore({"scratch": np.zeros(4)})
    s.attach(CopyPolicy(any_device), device_only=["scratch"])
    with pytest.raises(GraphError, match="CPU task 'c' uses handle 'scratch'.*device alone"):
        s.policy.plan(g, s)
    with pytest.raises(GraphError, match="not in the data store"):
        DataStore({"x": np.zeros(2)}).attach(CopyPolicy(any_device), device_only=["y"])


def test_gpu_only_handles_count_a_swapped_pair_as_one():
    g = TaskGraph("g")
    g.add_task("k", lambda ctx: None, "gpu", reads=["x", "a"], writes=["x_next", "scratch"])
    g.add_task("c", lambda ctx: None, "cpu", reads=["x"], writes=["b[0/2]"])
    g.add_task("l", lambda ctx: None, "gpu", reads=["scratch", "b"], writes=["y"])
    g.swap_after_step("x", "x_next")
    assert gpu_only_handles(g) == {"a", "scratch", "y"}


def test_a_swap_needs_both_handles_placed_alike(any_device):
    s = DataStore({"a": np.zeros(4), "b": np.zeros(4)})
    s.attach(CopyPolicy(any_device), device_only=["a"])
    with pytest.raises(GraphError, match="cannot swap: only 'a' is placed on the device alone"):
        s.swap("a", "b")


def test_copy_mode_keeps_host_arrays_in_pinned_memory(any_device):
    import pyopencl as cl

    values = np.arange(1000, dtype=np.float32)
    s = DataStore({"x": values, "empty": np.zeros((0, 2))})
    s.attach(CopyPolicy(any_device))
    staging = s.policy._pinned
    assert len(staging) == 1 and staging[0].flags & cl.mem_flags.ALLOC_HOST_PTR
    assert np.array_equal(s["x"], values) and s["empty"].shape == (0, 2)
    pageable = DataStore({"x": values})
    pageable.attach(CopyPolicy(any_device, pinned=False))
    assert pageable.policy._pinned == [] and np.array_equal(pageable.read("x"), values)


# -- modes -------------------------------------------------------------------------------------
def test_the_default_mode_follows_the_device_and_says_why(any_device_or_double):
    device = any_device_or_double
    mode, why = resolve_mode(None, device)
    if device.zero_copy:
        assert mode == "shared" and "has host-unified memory" in why
    else:
        assert mode == "copy" and "has no host-unified memory" in why
    assert device.name in why


def test_shared_on_a_discrete_device_is_refused_naming_it_and_the_way_out(device):
    double = device.as_discrete()
    with pytest.raises(GraphError) as info:
        resolve_mode("shared", double)
    message = str(info.value)
    assert double.name in message and "'copy'" in message and "'mapped'" in message
    assert "\n" not in message
    mode, why = resolve_mode("mapped", double)
    assert mode == "mapped" and "copies" in why
    assert policy_for("mapped", double).name == "mapped"
    assert not policy_for("mapped", double).zero_copy
    with pytest.raises(GraphError, match="memory mode must be one of shared, mapped, copy"):
        resolve_mode("zero", device)


# -- fine-grained SVM ----------------------------------------------------------------------
DOUBLE = "__kernel void double_it(__global float *x, const int n)"
DOUBLE += "{ const int i = get_global_id(0); if (i < n) x[i] *= 2.0f; }"


def test_svm_policy_shares_memory_without_maps(any_device):
    import pyopencl as cl

    device = any_device
    if not device.fine_grain_svm:
        pytest.skip(f"{device.name} has no fine-grained buffer SVM")
    s = DataStore({"x": np.arange(1000, dtype=np.float32), "empty": np.zeros((0, 3))})
    before = s["x"]
    s.attach(SVMPolicy(device))
    x = s["x"]
    assert x is not before and np.array_equal(x, np.arange(1000))  # moved into SVM memory
    assert s["empty"].shape == (0, 3)
    kernel = _kernel(device, DOUBLE, "double_it")
    kernel.set_args(s.buffer("x"), np.int32(1000))
    cl.enqueue_nd_range_kernel(device.queue, kernel, (1024,), None).wait()
    assert np.array_equal(x, 2 * np.arange(1000))  # the host sees the kernel's writes
    x[:10] = -1.0  # and the kernel sees the host's, with no map or copy
    cl.enqueue_nd_range_kernel(device.queue, kernel, (1024,), None).wait()
    assert np.array_equal(s.read("x")[:11], [-2.0] * 10 + [40.0])
    s.write("x", 1.0)
    assert s.read("x").sum() == 1000.0
    added = s.add("y", np.ones(4, np.int32))  # a handle added after attaching
    assert added is s["y"] and s.buffer("y") is not None


def test_svm_plan_inserts_nothing_and_shared_mode_picks_svm(any_device_or_double):
    device = any_device_or_double
    g = TaskGraph("g")
    g.add_task("k", lambda ctx: None, "gpu", writes=["x"])
    g.add_task("c", lambda ctx: None, "cpu", reads=["x"], writes=["x"])
    s = DataStore({"x": np.zeros(4)})
    if not device.zero_copy:
        with pytest.raises(GraphError, match="no host-unified memory"):
            policy_for("shared", device)
        return
    policy = policy_for("shared", device)
    s.attach(policy)
    plan = policy.plan(g, s)
    if device.fine_grain_svm:
        assert isinstance(policy, SVMPolicy) and plan.inserted == []
        assert plan.graph.names == ["k", "c"]
    else:
        assert isinstance(policy, MappedPolicy) and [t.kind for t in plan.inserted]


def test_svm_policy_refuses_a_device_without_fine_grained_svm():
    class NoSVM:
        name = "an OpenCL 1.2 device"
        fine_grain_svm = False

    with pytest.raises(GraphError, match="an OpenCL 1.2 device.*no fine-grained buffer SVM"):
        SVMPolicy(NoSVM())


def test_swap_exchanges_arrays_buffers_and_the_maps_held(any_device_or_double):
    device = any_device_or_double
    s = DataStore({"a": np.zeros(8, np.float32), "b": np.ones(8, np.float32)})
    policy = MappedPolicy(device)
    s.attach(policy)
    array_a, buffer_a = s["a"], s.buffer("a")
    policy._map(device.queue, s, "a", False, blocking=True)  # as a CPU task's plan leaves it
    s.swap("a", "b")
    assert s["b"] is array_a and s.buffer("b") is buffer_a and (s["a"] == 1).all()
    assert set(policy._maps) == {"b"}  # the map follows its buffer
    policy._unmap(device.queue, s, "b")
    device.queue.finish()
