"""HTML reports: timelines of one step in the style of Figure 4 of the seed paper, the
whole run's step series, comparisons with their noise, and tables.

Modules: :mod:`~profiles.report.styles` (span classes, colours by task family, number
rounding), :mod:`~profiles.report.steps` (which step is shown; a step's time by cause),
:mod:`~profiles.report.panels` (the timelines figure, critical path and slow spans drawn
on it), :mod:`~profiles.report.series` (step series), :mod:`~profiles.report.compare`
(the noise rule and comparison tables), :mod:`~profiles.report.tables` (one timeline's
tables) and :mod:`~profiles.report.page` (:func:`write_report`).

plotly is imported when a figure is made, so ``import profiles`` stays light.
"""

from .compare import differences, ratio_of_medians
from .page import write_report
from .panels import Panel, _row_label, figure_dict, make_panels, panel_rows, report_figure
from .steps import (
    STEP_CHOICES,
    StepIndexed,
    indexed,
    shown_step,
    step_breakdown,
    typical_distance,
    typical_step,
)
from .styles import STYLES, BarStyle, class_styles, fmt, fmt_pct, span_classes
from .tables import run_stats, timeline_tables

__all__ = [
    "STEP_CHOICES",
    "STYLES",
    "BarStyle",
    "StepIndexed",
    "Panel",
    "_row_label",
    "class_styles",
    "differences",
    "figure_dict",
    "fmt",
    "fmt_pct",
    "indexed",
    "make_panels",
    "panel_rows",
    "ratio_of_medians",
    "report_figure",
    "run_stats",
    "shown_step",
    "span_classes",
    "step_breakdown",
    "timeline_tables",
    "typical_distance",
    "typical_step",
    "write_report",
]
