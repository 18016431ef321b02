"""The replay's simulated clock: processor sharing and the CPU tasks' slowdown curve."""

import pytest

from taskgraph.replay import SimClock, slowdown_key
from taskgraph.replay.clock import work

pytestmark = pytest.mark.timeout(60)


def ends(clock, jobs):
    """Run ``jobs`` ((seconds, demand, role) each) from time 0; their end times."""
    out = {}

    def proc(i, seconds, demand, role):
        yield work(seconds, demand, role)
        out[i] = clock.now

    for i, job in enumerate(jobs):
        clock.start(proc(i, *job))
    clock.run()
    return [out[i] for i in range(len(jobs))]


def test_slowdown_key_caps_the_other_busy_tasks():
    assert slowdown_key(True, 0) == "throughout/0"
    assert slowdown_key(False, 5) == "none/2"


def test_without_a_curve_busy_threads_share_the_cores():
    # three busy threads on two cores: 2/3 speed until the first ends
    assert ends(SimClock(2), [(1.0, 1, "cpu")] * 3) == pytest.approx([1.5] * 3)
    # a kernel on two host threads beside a CPU task: 3 threads on 2 cores
    assert ends(SimClock(2), [(1.0, 1, "cpu"), (1.0, 2, "kernel")]) == pytest.approx([1.5, 1.5])


def test_a_cpu_task_runs_at_its_curves_speed_for_what_runs_beside_it():
    curve = {"none/0": 1.0, "none/1": 2.0, "throughout/0": 1.0}
    # two CPU tasks side by side on two cores: half speed each (sharing: full speed)
    assert ends(SimClock(2, cpu_slowdown=curve), [(1.0, 1, "cpu")] * 2) == pytest.approx([2, 2])
    # the shorter one ends at 1.0 (0.5 done at half speed); the other runs alone after
    got = ends(SimClock(2, cpu_slowdown=curve), [(0.5, 1, "cpu"), (1.0, 1, "cpu")])
    assert got == pytest.approx([1.0, 1.5])
    # beside a kernel, alone: full speed; the kernel still shares (3 threads, 2 cores)
    got = ends(SimClock(2, cpu_slowdown=curve), [(1.0, 1, "cpu"), (1.0, 2, "kernel")])
    assert got == pytest.approx([1.0, 1.0 + 1 / 3])
    # a level the curve lacks (beside a kernel, another task busy): processor sharing
    got = ends(SimClock(2, cpu_slowdown=curve), [(1.0, 1, "cpu")] * 2 + [(3.0, 2, "kernel")])
    assert got[:2] == pytest.approx([2.0, 2.0])
    # no host cores to share: the curve is not used
    assert ends(SimClock(None, cpu_slowdown=curve), [(1.0, 1, "cpu")] * 2) == [1.0, 1.0]
