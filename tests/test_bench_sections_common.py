"""What the bench's sections share (``sim_tasks.bench.sections.common``): a block's CPU
and wall time, and a step ratio split into CPU work and core use. Fabricated blocks, no
timing asserted."""

import math

import pytest

from sim_tasks.bench.sections.common import BlockUse, with_use, work_and_packing


def test_block_use_per_step_and_cores_busy():
    use = BlockUse(steps=4, wall_s=0.010, cpu_s=0.015)
    assert use.wall_ms_per_step == pytest.approx(2.5)
    assert use.cpu_ms_per_step == pytest.approx(3.75)
    assert use.cores_busy(2) == pytest.approx(0.75)
    assert BlockUse(3, 0.0, 0.0).cores_busy(2) == 0.0


def test_with_use_returns_the_block_result_and_counts_its_cpu_time():
    def spin():
        total = 0
        for i in range(200_000):
            total += i
        return total

    result, use = with_use(spin, steps=2)
    assert result == sum(range(200_000))
    assert use.steps == 2 and use.wall_s > 0 and use.cpu_s >= 0


def test_work_and_packing_splits_the_ratio_exactly_per_round():
    # step: 3 ms a step of wall, 4.8 ms of CPU (80 % of 2 cores); the reference: 2 ms of
    # wall, 3.9 ms of CPU (97.5 %)
    step = [BlockUse(10, 0.030, 0.048)]
    ref = [BlockUse(10, 0.020, 0.039)]
    split = work_and_packing(step, ref, cores=2)
    assert split["step_per_reference"] == pytest.approx(1.5)
    assert split["cpu_per_reference"] == pytest.approx(4.8 / 3.9)
    assert split["cores_busy"] == pytest.approx(0.8)
    assert split["reference_cores_busy"] == pytest.approx(0.975)
    # the identity: ratio = work x (reference's core use / step's)
    identity = split["cpu_per_reference"] * split["reference_cores_busy"] / split["cores_busy"]
    assert identity == pytest.approx(split["step_per_reference"])
    # 4.8 ms of CPU on 2 cores is 2.4 ms at best, over the reference's 2 ms
    assert split["packed_per_reference"] == pytest.approx(1.2)


def test_work_and_packing_takes_medians_over_rounds():
    step = [BlockUse(1, w, c) for w, c in ((3.0, 4.0), (5.0, 4.0), (4.0, 4.0))]
    ref = [BlockUse(1, 2.0, 4.0)] * 3
    split = work_and_packing(step, ref, cores=2)
    assert split["step_per_reference"] == pytest.approx(2.0)
    assert split["cpu_per_reference"] == pytest.approx(1.0)
    assert split["cores_busy"] == pytest.approx(0.5)
    assert math.isclose(split["packed_per_reference"], 1.0)


@pytest.mark.parametrize("step, ref", [([], []), ([BlockUse(1, 1.0, 1.0)], [])])
def test_work_and_packing_needs_one_reference_block_per_block(step, ref):
    with pytest.raises(ValueError, match="one reference block per block"):
        work_and_packing(step, ref, cores=2)
