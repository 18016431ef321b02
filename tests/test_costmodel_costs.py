"""Fitted costs for a graph rebuilt with other part counts (``FittedCosts.repartitioned``):
a split family's compute share, the bytes its parts touch and its fixed call cost, on
synthetic recordings whose answer is known."""

import pytest

from profiles import Recorder, fit_costs
from profiles.costmodel import QUANTILES, FittedCosts, TaskCost
from profiles.costmodel.costs import family_part_bytes
from taskgraph import FixedCosts, Machine, ReplayExecutor
from taskgraph.replay import graph_from_description

pytestmark = pytest.mark.timeout(120)

US = 1e-6
BANDWIDTH_GB_S = 16.0  # 16 kB a µs
LOCAL_BYTES = 160_000  # a part's own force buffer, zeroed whole by every part: 10 µs
READ_BYTES = 400_000  # read by the family, split among its parts: 25 µs in all
COMPUTE_US = 300.0  # the family's arithmetic, split among its parts
FIXED_US = 2.0  # calling one part


def family(parts, affinity="cpu"):
    """A ``run.structure`` with a family ``ls[i]`` of ``parts`` parts of ``affinity``,
    each reading its share of ``pos`` and writing a whole buffer of its own
    (``local[i/parts]``; one part writes ``force`` itself), then a task ``use`` of their
    results."""
    own = [f"local[{i}/{parts}]" for i in range(parts)] if parts > 1 else ["force"]
    tasks = [
        {"name": f"ls[{i}]", "affinity": affinity, "reads": ["pos"], "writes": [own[i]]}
        for i in range(parts)
    ]
    tasks.append({"name": "use", "affinity": "cpu", "reads": ["local", "force"], "writes": []})
    handles = {
        "pos": [READ_BYTES, 1000],
        "local": [LOCAL_BYTES * parts, parts] if parts > 1 else [0, 0],
        "force": [LOCAL_BYTES, 1000],
    }
    return {"name": "g", "tasks": tasks, "handles": handles}


def true_part_us(parts):
    """What one part of ``family(parts)`` costs: its call, the buffer it zeroes whole, its
    share of the reads and of the compute."""
    return FIXED_US + (LOCAL_BYTES + (READ_BYTES + COMPUTE_US * 16e3) / parts) / 16e3


def recorded(parts, steps=6):
    """A fitted recording of ``family(parts)`` run on ``parts`` workers, a core each."""
    description = family(parts)
    cpu = {f"ls[{i}]": true_part_us(parts) * US for i in range(parts)}
    recorder = Recorder()
    executor = ReplayExecutor(
        Machine(cpu_workers=parts), FixedCosts(cpu={**cpu, "use": 5 * US}), recorder
    )
    executor.run(
        graph_from_description(description),
        steps=steps,
        meta={"memory": "host", "graph": description},
    )
    return fit_costs(recorder.timeline()), description


def test_a_part_touches_its_own_labels_whole_and_a_whole_handle_by_its_share():
    three = family_part_bytes(family(3))
    assert three == {f"ls[{i}]": pytest.approx(LOCAL_BYTES + READ_BYTES / 3) for i in range(3)}
    assert family_part_bytes(family(1)) == {"ls[0]": LOCAL_BYTES + READ_BYTES}
    # where a part ran is its recorded kind, not its affinity: an ``any`` part counts too
    assert family_part_bytes(family(3, affinity="any")) == three


@pytest.mark.parametrize(("source", "target"), [(3, 1), (1, 3), (3, 2), (2, 3)])
def test_a_family_whose_parts_each_zero_a_buffer_is_reproduced_at_both_part_counts(source, target):
    fitted, description = recorded(source)
    assert fitted.tasks["ls[0]"].median_us == pytest.approx(true_part_us(source), abs=1e-3)
    costs, estimated = fitted.repartitioned(
        description, family(target), BANDWIDTH_GB_S, fixed_us=FIXED_US
    )
    assert estimated == {}
    names = {n for n in costs.tasks if n.startswith("ls[")}
    assert names == {f"ls[{i}]" for i in range(target)}
    for name in names:
        assert costs.tasks[name].median_us == pytest.approx(true_part_us(target), abs=0.01)
        # every step's figure moves with it, so a "steps" replay draws the new cost
        by_step = costs.tasks[name].work_by_step_us
        assert by_step and all(v == pytest.approx(true_part_us(target), abs=0.01) for v in by_step)
    # the family's total grows by the buffer each added part zeroes, and its call
    rebuilt_total = sum(costs.tasks[n].median_us for n in names)
    recorded_total = sum(fitted.tasks[f"ls[{i}]"].median_us for i in range(source))
    per_added_part = FIXED_US + LOCAL_BYTES / 16e3
    assert rebuilt_total - recorded_total == pytest.approx(
        (target - source) * per_added_part, abs=0.03
    )
    assert costs.tasks["use"] == fitted.tasks["use"]


def test_the_recorded_part_count_keeps_its_costs():
    fitted, description = recorded(3)
    same, estimated = fitted.repartitioned(description, family(3), BANDWIDTH_GB_S)
    assert same.tasks == fitted.tasks and estimated == {}


def test_a_part_cheaper_than_its_fixed_part_is_all_fixed_part():
    # 15 µs recorded, below its fixed part of 2 + (160 + 133) kB / 16 GB/s = 20.3 µs: all
    # of it scales with the fixed part, to 2 + 560 kB / 16 GB/s = 37 µs (x 1.82)
    cost = TaskCost(kind="cpu", work_us=[15.0] * len(QUANTILES), steps=3)
    fitted = FittedCosts(tasks={f"ls[{i}]": cost for i in range(3)})
    costs, _ = fitted.repartitioned(family(3), family(1), BANDWIDTH_GB_S, fixed_us=FIXED_US)
    old_fixed = FIXED_US + (LOCAL_BYTES + READ_BYTES / 3) / 16e3
    new_fixed = FIXED_US + (LOCAL_BYTES + READ_BYTES) / 16e3
    assert costs.tasks["ls[0]"].median_us == pytest.approx(15.0 * new_fixed / old_fixed)


def _cost(us):
    return TaskCost(kind="cpu", work_us=[us] * len(QUANTILES), steps=10)


def test_a_family_the_recording_lacks_costs_its_bytes_over_the_bandwidth():
    fitted = FittedCosts(tasks={"keys[0]": _cost(300.0), "solo": _cost(5.0)})
    before = {
        "tasks": [
            {"name": "keys[0]", "affinity": "cpu", "reads": [], "writes": ["k"], "after": []},
            {"name": "solo", "affinity": "cpu", "reads": ["k"], "writes": [], "after": []},
        ],
        "handles": {"k": [8, 1]},
    }
    merge = [
        {"name": f"merge[{i}]", "affinity": "cpu", "reads": ["buf"], "writes": [f"out[{i}/2]"]}
        for i in range(2)
    ]
    after = {
        "tasks": [before["tasks"][0], *merge, before["tasks"][1]],
        "handles": {"buf": [400_000, 4], "out": [200_000, 2], "k": [8, 1]},
    }
    costs, estimated = fitted.repartitioned(before, after, bandwidth_gb_s=10.0)
    # a part: half the whole buffer it reads (200 kB) and its own half of out (100 kB)
    # over 10 GB/s = 30 us, plus the cheapest task's 5 us as its call
    assert estimated == {"merge[0]": pytest.approx(35.0), "merge[1]": pytest.approx(35.0)}
    assert costs.work_s("merge[1]", "cpu", 3) == pytest.approx(35e-6)
    assert costs.tasks["keys[0]"].median_us == 300.0  # a recorded family keeps its costs
    with pytest.raises(ValueError, match="bandwidth_gb_s must be positive, got 0"):
        fitted.repartitioned(before, after, bandwidth_gb_s=0)


def test_a_gpu_family_splits_its_device_time():
    kernel = TaskCost(
        kind="kernel", work_us=[90.0] * len(QUANTILES), commands=[["k", "gpu_kernel", 90.0]]
    )
    fitted = FittedCosts(tasks={f"g[{i}]": kernel for i in range(2)})
    rows = [{"name": f"g[{i}]", "affinity": "gpu", "reads": [], "writes": []} for i in range(3)]
    costs, estimated = fitted.repartitioned(
        {"tasks": rows[:2], "handles": {}}, {"tasks": rows, "handles": {}}, 16.0
    )
    assert estimated == {}
    assert costs.tasks["g[2]"].median_us == pytest.approx(60.0)
    assert costs.tasks["g[2]"].commands == [["k", "gpu_kernel", pytest.approx(60.0)]]


def test_a_cpu_family_keeps_its_fixed_part_whatever_its_parts_affinity():
    # the rebuilt graph's parts may run on either side (``any``): they were recorded as
    # CPU tasks, so they keep the call and the bytes, as ``cpu`` parts do
    fitted, description = recorded(3)
    for affinity in ("cpu", "any"):
        costs, estimated = fitted.repartitioned(
            recorded_structure=description,
            description=family(1, affinity),
            bandwidth_gb_s=BANDWIDTH_GB_S,
            fixed_us=FIXED_US,
        )
        assert estimated == {}
        assert costs.tasks["ls[0]"].median_us == pytest.approx(true_part_us(1), abs=0.01)


def test_a_cpu_part_the_recorded_structure_lacks_is_refused():
    fitted = FittedCosts(tasks={f"ls[{i}]": _cost(30.0) for i in range(3)})
    with pytest.raises(ValueError, match=r"CPU task 'ls\[2\]' is not a task of the recorded"):
        fitted.repartitioned(family(2), family(1), BANDWIDTH_GB_S, fixed_us=FIXED_US)


def test_a_family_the_recording_lacks_gets_no_estimate_if_a_part_may_run_on_the_device():
    fitted = FittedCosts(tasks={"solo": _cost(5.0)})
    parts = [
        {"name": f"merge[{i}]", "affinity": a, "reads": ["buf"], "writes": []}
        for i, a in enumerate(("cpu", "any"))
    ]
    after = {"tasks": parts, "handles": {"buf": [400_000, 4]}}
    costs, estimated = fitted.repartitioned({"tasks": []}, after, bandwidth_gb_s=10.0)
    assert estimated == {} and set(costs.tasks) == {"solo"}


def _figures(*work_us):
    return TaskCost(
        kind="cpu",
        work_us=list(work_us),
        commands=[["k", "gpu_kernel", 8.0]],
        work_by_step_us=[work_us[0], None],
    )


def test_rescaled_replaces_the_fixed_part_and_scales_the_rest():
    cost = _figures(1.0, 4.0, 10.0)
    # above the fixed part of 4: new fixed 6 + (w - 4) * 0.5; below it: w * 6 / 4
    scaled = cost.rescaled(0.5, fixed_us=4.0, new_fixed_us=6.0)
    assert scaled.work_us == [1.5, 6.0, 9.0]
    assert scaled.work_by_step_us == [1.5, None]
    assert scaled.commands == [["k", "gpu_kernel", 4.0]]
    assert cost.rescaled(0.5).work_us == [0.5, 2.0, 5.0]  # no fixed part: all scales


def test_rescaled_with_no_fixed_part_adds_the_new_one_to_every_figure():
    # a free recorded figure (0 µs) still costs the new fixed part
    scaled = _figures(0.0, 4.0, 10.0).rescaled(0.5, fixed_us=0.0, new_fixed_us=3.0)
    assert scaled.work_us == [3.0, 5.0, 8.0]
    assert scaled.work_by_step_us == [3.0, None]
