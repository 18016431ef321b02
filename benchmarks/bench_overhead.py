"""asv benchmarks of the scheduler's overhead per task (``profiles.overhead``): graphs of
empty tasks, with the recording on and off, in us per task."""

import math

from ._common import device

#: Sizes of the overhead benchmark; the tests shrink them.
SIZES = {"width": 100, "steps": 10, "repeats": 3, "timed_width": 50, "timed_steps": 5}
CASES = ["cpu-wide", "cpu-chain", "gpu-chain", "ping-pong"]
RECORDING = ["unrecorded", "recorded"]


class SchedulerOverhead:
    """``profiles.overhead.measure`` once; us per task of each case, recorded or not."""

    params = (CASES, RECORDING)
    param_names = ["graph", "recording"]
    timeout = 600

    def setup_cache(self):
        try:
            from profiles import overhead
        except ImportError as exc:  # pragma: no cover - a commit before the benchmark
            raise NotImplementedError(str(exc)) from exc
        device()  # PoCL's thread cap before the benchmark opens its device
        return overhead.measure(SIZES["width"], SIZES["steps"], SIZES["repeats"], 1)

    def track_per_task_us(self, figures, graph, recording):
        value = figures.get(f"{graph}/{recording}")
        return math.nan if value is None else float(value)

    track_per_task_us.unit = "us"


class EmptyCpuGraph:
    """Wall time of ``timed_steps`` steps of ``timed_width`` independent empty CPU tasks
    on one worker, recording off: the scheduler alone."""

    number = 1
    repeat = 10
    warmup_time = 0.0

    def setup(self):
        try:
            import numpy as np

            from profiles.overhead import cpu_graph
            from taskgraph import DataStore, ThreadedExecutor
        except ImportError as exc:  # pragma: no cover
            raise NotImplementedError(str(exc)) from exc
        self.graph = cpu_graph(SIZES["timed_width"], chain=False)
        self.data = DataStore({h: np.zeros(1) for h in self.graph.handles()})
        self.executor = ThreadedExecutor(1, None, None)

    def time_steps(self):
        self.executor.run(self.graph, self.data, steps=SIZES["timed_steps"])
