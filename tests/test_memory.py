import numpy as np
import pytest

from taskgraph import DataStore, GraphError, SharedPolicy, SVMPolicy, aligned_copy
from taskgraph.memory import HOST_ALIGNMENT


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


def test_shared_policy_is_zero_copy(device):
    import pyopencl as cl

    s = DataStore({"x": np.arange(1024, dtype=np.float32)})
    s.attach(SharedPolicy(device))
    mapped, ev = cl.enqueue_map_buffer(
        device.queue, s.buffer("x"), cl.map_flags.READ, 0, (1024,), np.float32
    )
    ev.wait()
    assert mapped.ctypes.data == s["x"].ctypes.data
    mapped.base.release(device.queue)
    device.queue.finish()


# -- fine-grained SVM ----------------------------------------------------------------------
DOUBLE = "__kernel void double_it(__global float *x, const int n)"
DOUBLE += "{ const int i = get_global_id(0); if (i < n) x[i] *= 2.0f; }"


def _double(device):
    import pyopencl as cl

    return cl.Kernel(cl.Program(device.context, DOUBLE).build(), "double_it")


def test_svm_policy_shares_memory_without_maps(device):
    import pyopencl as cl

    if not device.fine_grain_svm:
        pytest.skip(f"{device.name} has no fine-grained buffer SVM")
    s = DataStore({"x": np.arange(1000, dtype=np.float32), "empty": np.zeros((0, 3))})
    before = s["x"]
    s.attach(SVMPolicy(device))
    x = s["x"]
    assert x is not before and np.array_equal(x, np.arange(1000))  # moved into SVM memory
    assert s["empty"].shape == (0, 3)
    kernel = _double(device)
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


def test_svm_plan_inserts_nothing_and_shared_policy_picks_svm(device):
    from taskgraph import TaskGraph, shared_policy

    g = TaskGraph("g")
    g.add_task("k", lambda ctx: None, "gpu", writes=["x"])
    g.add_task("c", lambda ctx: None, "cpu", reads=["x"], writes=["x"])
    s = DataStore({"x": np.zeros(4)})
    policy = shared_policy(device)
    s.attach(policy)
    plan = policy.plan(g, s)
    if device.fine_grain_svm:
        assert isinstance(policy, SVMPolicy) and plan.inserted == []
        assert plan.graph.names == ["k", "c"]
    else:
        assert isinstance(policy, SharedPolicy) and [t.kind for t in plan.inserted]


def test_svm_policy_refuses_a_device_without_fine_grained_svm(device):
    class NoSVM:
        name = "an OpenCL 1.2 device"
        fine_grain_svm = False

    with pytest.raises(GraphError, match="an OpenCL 1.2 device.*no fine-grained buffer SVM"):
        SVMPolicy(NoSVM())


def test_swap_exchanges_arrays_buffers_and_the_maps_held(device):
    s = DataStore({"a": np.zeros(8, np.float32), "b": np.ones(8, np.float32)})
    policy = SharedPolicy(device)
    s.attach(policy)
    array_a, buffer_a = s["a"], s.buffer("a")
    policy._map(device.queue, s, "a", False, blocking=True)  # as a CPU task's plan leaves it
    s.swap("a", "b")
    assert s["b"] is array_a and s.buffer("b") is buffer_a and (s["a"] == 1).all()
    assert set(policy._maps) == {"b"}  # the map follows its buffer
    policy._unmap(device.queue, "b")
    device.queue.finish()
