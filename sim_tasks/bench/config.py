"""What the benchmark suite runs: :class:`SuiteConfig` and its two sizes, :data:`QUICK`
(``hetsim bench --quick``) and :data:`FULL` (``hetsim bench``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SuiteConfig:
    """What the suite runs. Times in s, counts of steps unless named otherwise."""

    name: str = "quick"
    paper_scene: str = "paper"  #: a preset or TOML file; its small discs feed the reference
    #: ``shared`` uses the device's best zero-copy mechanism (fine-grained SVM on PoCL);
    #: ``mapped`` forces map/unmap commands, for comparison.
    modes: tuple[str, ...] = ("shared", "mapped", "copy")
    cpu_workers: int | None = None  #: None: cores - 1, at least 1 (as ``hetsim run``)
    paper_steps: int = 200  #: per run (the first is warm-up)
    paper_repeats: int = 3  #: runs per mode
    reference_steps: int = 20  #: reference steps per block (one block before each run, one after)
    recording_blocks: int = 8  #: ABBA pairs of (recorded, unrecorded) blocks
    recording_block_steps: int = 40
    overhead_width: int = 100  #: empty tasks a step
    overhead_steps: int = 10
    overhead_repeats: int = 3
    overhead_rounds: int = 3  #: calls of profiles.overhead.measure; the best of them counts
    scaling_counts: tuple[int, ...] = (10_000, 30_000, 50_000, 100_000, 300_000, 1_000_000)
    scaling_ratio_count: int = 50_000  #: N of the headline hetsim / reference ratio
    scaling_block_s: float = 0.2  #: time budget of one block, s
    scaling_blocks: int = 6  #: hetsim blocks, each between two reference blocks
    scaling_min_steps: int = 4
    scaling_max_steps: int = 150
    impact_restitutions: tuple[float, ...] = (0.5,)
    gas_side: int = 20  #: the gas is gas_side^2 small discs and 2 large ones
    gas_steps: int = 2000
    gas_samples: int = 10  #: energy samples over the run (plus the start)
    gas_precisions: tuple[str, ...] = ("float32", "float64")
    replay_small: int = 20_000  #: small discs of the replay's scene (:func:`replay_scene`)
    replay_large: int = 200
    replay_steps: int = 150  #: per recorded run (the first is warm-up)
    replay_rounds: int = 3  #: rounds of (shared 3 workers, copy 3 workers, shared 1 worker)


QUICK = SuiteConfig()


FULL = SuiteConfig(
    name="full",
    paper_steps=300,
    paper_repeats=5,
    reference_steps=30,
    recording_blocks=8,
    recording_block_steps=50,
    overhead_width=200,
    overhead_steps=20,
    overhead_repeats=5,
    overhead_rounds=3,
    scaling_counts=(10_000, 20_000, 50_000, 100_000, 200_000, 500_000, 1_000_000),
    scaling_block_s=0.6,
    scaling_blocks=7,
    scaling_max_steps=300,
    impact_restitutions=(0.3, 0.5, 0.9),
    gas_steps=5000,
    gas_samples=25,
    replay_steps=200,
    replay_rounds=5,
)
