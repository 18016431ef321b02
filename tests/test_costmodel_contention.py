"""The CPU tasks' slowdown curve fitted from what ran beside each span, on hand-built
timelines whose answer is known (no OpenCL needed)."""

import pytest

from profiles import Timeline
from profiles.costmodel import FittedCosts, cpu_bins, cpu_slowdown, curve_work
from profiles.timeline import Event
from taskgraph import GPU_LANE_NAME, QUEUE_LANE_NAME
from taskgraph.replay import Machine

pytestmark = pytest.mark.timeout(60)

LANES = [GPU_LANE_NAME, "cpu-worker-0", "cpu-worker-1", "cpu-worker-2", QUEUE_LANE_NAME]
QUEUE = LANES.index(QUEUE_LANE_NAME)
US = 1000  # ns


def timeline(pattern, steps=3):
    """``pattern``: (lane, task, kind, start µs, end µs) of one step, repeated ``steps``
    times 10 ms apart."""
    events, bounds = [], []
    for step in range(steps):
        base = step * 10_000 * US
        for lane, task, kind, a, b in pattern:
            events.append(Event(step, lane, task, kind, base + a * US, base + b * US))
        bounds.append((step, base, base + 5_000 * US))
    events.sort(key=lambda e: (e.start_ns, e.end_ns))
    return Timeline(lanes=LANES, events=events, steps=bounds)


# Three tasks alone (100 µs each), two side by side at half speed, three at a third,
# then beside a kernel: one alone at full speed, two side by side at 1/1.5.
MIXED = [
    (1, "a", "cpu", 0, 100),
    (2, "b", "cpu", 100, 200),
    (3, "c", "cpu", 200, 300),
    (1, "a", "cpu", 300, 500),
    (2, "b", "cpu", 300, 500),
    (1, "a", "cpu", 600, 900),
    (2, "b", "cpu", 600, 900),
    (3, "c", "cpu", 600, 900),
    (QUEUE, "k", "gpu_kernel", 1000, 2000),
    (1, "a", "cpu", 1100, 1200),
    (1, "a", "cpu", 1300, 1450),
    (2, "b", "cpu", 1300, 1450),
]


def test_cpu_bins_name_what_ran_beside_each_span():
    bins = cpu_bins(timeline(MIXED, steps=1), skip_steps=0, busy_kinds=("cpu",))
    assert [(t, k) for t, k, _ in bins] == [
        ("a", "none/0"),
        ("b", "none/0"),
        ("c", "none/0"),
        ("a", "none/1"),
        ("b", "none/1"),
        ("a", "none/2"),
        ("b", "none/2"),
        ("c", "none/2"),
        ("a", "throughout/0"),
        ("a", "throughout/1"),
        ("b", "throughout/1"),
    ]
    assert bins[3][2] == 200 * US
    # a device taking no host core: no kernel counts
    assert {k for _, k, _ in cpu_bins(timeline(MIXED, 1), 0, host_kernels=False)} == {
        "none/0",
        "none/1",
        "none/2",
    }


def test_cpu_slowdown_is_each_bin_over_the_tasks_alone_time():
    curve = cpu_slowdown(timeline(MIXED), skip_steps=0)
    assert curve == pytest.approx(
        {
            "none/0": 1.0,
            "none/1": 2.0,
            "none/2": 3.0,
            "throughout/0": 1.0,
            "throughout/1": 1.5,
            # no span there: linear from the two levels below
            "throughout/2": 2.0,
        }
    )


def test_cpu_slowdown_leaves_out_levels_it_cannot_extrapolate():
    # one worker and no kernel: only alone spans, no other level to go by
    alone = [(1, "a", "cpu", 0, 100), (1, "b", "cpu", 200, 250)]
    assert cpu_slowdown(timeline(alone), skip_steps=0) == {"none/0": 1.0}
    # a task seen alone fewer than 3 times sets no ratio
    assert cpu_slowdown(timeline(MIXED, steps=1), skip_steps=0) == {}
    # a dispatch beside a CPU task is not another busy CPU task
    beside = [*alone, (0, "k", "dispatch", 0, 100)]
    assert cpu_slowdown(timeline(beside), skip_steps=0) == {"none/0": 1.0}


def test_curve_work_counts_each_piece_at_its_slowdown():
    span = Event(0, 1, "a", "cpu", 0, 1000 * US)
    busy = [(500 * US, 2000 * US, 2), (0, 1000 * US, 1)]  # the second is the span's own lane
    curve = {"none/0": 1.0, "none/1": 2.0}
    shared = pytest.fail  # every piece has a figure
    assert curve_work(span, [], busy, curve, shared) == pytest.approx(750e-6)
    assert curve_work(span, [], busy, curve, shared, end_ns=500 * US) == pytest.approx(500e-6)
    # beside a kernel, where the curve has no figure: the sharing work of that piece
    pieces = []

    def sharing(a, b):
        pieces.append((a, b))
        return 1e-6

    kernel = [(800 * US, 900 * US)]
    work = curve_work(span, kernel, busy, curve, sharing)
    assert pieces == [(800 * US, 900 * US)]
    assert work == pytest.approx(500e-6 + 150e-6 + 1e-6 + 50e-6)


def test_the_curve_is_saved_with_the_cost_model(tmp_path):
    costs = FittedCosts(tasks={}, cpu_slowdown={"none/0": 1.0, "none/1": 1.8})
    assert FittedCosts.load(costs.save(tmp_path / "costs.json")).cpu_slowdown == {
        "none/0": 1.0,
        "none/1": 1.8,
    }


def test_the_fitted_curve_says_which_cores_it_describes(tmp_path):
    curve = {"none/0": 1.0, "none/1": 1.8}
    costs = FittedCosts(
        tasks={}, cpu_slowdown=curve, recorded={"host_cores": 2, "device_host_threads": 2}
    )
    assert costs.slowdown_fitted_on == (2, 2)
    assert FittedCosts.load(costs.save(tmp_path / "costs.json")).slowdown_fitted_on == (2, 2)
    # a model saved before the fit noted them: unknown, the replay keeps the curve
    assert FittedCosts(tasks={}, cpu_slowdown=curve).slowdown_fitted_on is None
    here = Machine(name="here", host_cores=2, device_host_threads=2)
    there = Machine(name="there", host_cores=8, device_host_threads=0)
    assert costs.slowdown_note(curve, here) == "the recording's slowdown curve"
    assert costs.slowdown_note({}, there) == (
        "processor sharing: the slowdown curve was fitted on 2 host cores with 2 device "
        "host threads, there has 8 and 0"
    )
    assert (
        FittedCosts(tasks={})
        .slowdown_note({}, there)
        .startswith("processor sharing (the cost model has no slowdown curve)")
    )
