"""profiles: recording, timelines, statistics, reports and trace export.

Plugs into ``taskgraph`` as an observer; never imports ``sim_tasks`` or ``kernels``.
"""

from .aggregate import Histogram, RunAggregates
from .costmodel import FittedCosts, TaskCost, fit_costs, fit_link
from .critical_path import critical_path
from .recorder import Recorder
from .report import report_figure, write_report
from .run import InsertedTask, Particles, RunDescription
from .stats import (
    default_skip_steps,
    idle_by_cause,
    median_step,
    overlap_fraction,
    percentiles,
    step_summary,
    task_durations_ms,
    task_stats,
    unrecorded_ms,
    utilisation,
    warmup_steps,
    whole_run,
)
from .timeline import Event, Timeline, read_stream
from .trace import (
    check_nesting,
    chrome_trace,
    merged_chrome_trace,
    save_chrome_trace,
    save_merged_chrome_trace,
)

__all__ = [
    "Event",
    "FittedCosts",
    "Histogram",
    "InsertedTask",
    "Particles",
    "Recorder",
    "RunAggregates",
    "RunDescription",
    "TaskCost",
    "Timeline",
    "check_nesting",
    "chrome_trace",
    "critical_path",
    "default_skip_steps",
    "fit_costs",
    "fit_link",
    "idle_by_cause",
    "median_step",
    "overlap_fraction",
    "percentiles",
    "read_stream",
    "report_figure",
    "save_chrome_trace",
    "save_merged_chrome_trace",
    "merged_chrome_trace",
    "step_summary",
    "task_durations_ms",
    "task_stats",
    "unrecorded_ms",
    "utilisation",
    "warmup_steps",
    "whole_run",
    "write_report",
]
