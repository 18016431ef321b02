from fractions import Fraction

import numpy as np
import pytest

from taskgraph import Affinity, GraphError, Task, part, part_range
from taskgraph.task import HandleRef


def noop(ctx):
    pass


def test_parts_are_disjoint_and_whole_overlaps_parts():
    a, b, whole = HandleRef.parse("f[0/2]"), HandleRef.parse("f[1/2]"), HandleRef.parse("f")
    assert (a.lo, a.hi) == (Fraction(0), Fraction(1, 2))
    assert not a.overlaps(b)
    assert whole.overlaps(a) and whole.overlaps(b)
    assert HandleRef.parse("f[1/4]").overlaps(HandleRef.parse("f[0/2]"))
    assert not HandleRef.parse("f[2/4]").overlaps(HandleRef.parse("f[0/2]"))
    assert not HandleRef.parse("g").overlaps(whole)


def test_part_helpers_agree():
    assert part("x", 0, 1) == "x" and part("x", 1, 3) == "x[1/3]"
    ranges = [part_range(10, i, 3) for i in range(3)]
    assert ranges == [(0, 3), (3, 6), (6, 10)]


@pytest.mark.parametrize("bad", ["f[2/2]", "f[0/0]", "f[", "", "f[a/b]"])
def test_malformed_handles_are_named(bad):
    with pytest.raises(GraphError, match="handle"):
        Task("t", noop, "cpu", reads=[bad])


def test_unknown_affinity_names_task_and_value():
    with pytest.raises(GraphError, match=r"task 'k'.*unknown affinity 'fpga'"):
        Task("k", noop, "fpga")


def test_affinity_accepts_enum_and_case():
    assert Task("a", noop, "GPU").affinity is Affinity.GPU
    assert Task("b", noop, Affinity.CPU).affinity is Affinity.CPU


def test_fn_must_be_callable():
    with pytest.raises(GraphError, match="callable"):
        Task("t", 42, "cpu")


def test_kernel_access_reads_what_enters_the_task_and_writes_what_any_kernel_writes():
    from taskgraph import In, InOut, Out, Unused, kernel_access

    count = (In("pos"), np.int32(4), Out("cell"), Out("count"))
    scan = (In("count"), Out("start"), InOut("carry"))
    order = (In("cell"), In("start"), Unused("lo"), InOut("count"), Out("sorted"))
    reads, writes = kernel_access([count, scan, order])
    # count, cell and start are produced inside the task: not read from outside it
    assert reads == ("pos", "carry")
    assert writes == ("cell", "count", "start", "carry", "sorted")
    # within one kernel an InOut reads before it writes
    assert kernel_access([(InOut("x"),)]) == (("x",), ("x",))
    assert kernel_access([(Unused("x"), np.float32(1))]) == ((), ())


@pytest.mark.parametrize("bad", ["", "f[0/2]", 3])
def test_a_kernel_argument_is_a_whole_handle(bad):
    from taskgraph import In

    with pytest.raises(GraphError, match="whole handle name"):
        In(bad)


def test_a_kernel_argument_has_an_access_mode():
    from taskgraph.task import HandleArg

    with pytest.raises(GraphError, match="In, Out, InOut or Unused"):
        HandleArg("x")
