"""Controllers side by side on one scenario: ``mmteleop compare`` (issue 15).

:func:`run_compare` runs and records each controller (:mod:`.run`);
:func:`segment_metrics` measures a run per ``eps`` segment (:mod:`.metrics`);
:mod:`.report` writes the table (Markdown, CSV) and the overlay figure.
"""

from __future__ import annotations

from mmteleop.compare.metrics import SegmentMetrics, segment_metrics, still_section
from mmteleop.compare.report import markdown_table, write_csv, write_figure, write_markdown
from mmteleop.compare.run import ControllerRun, controller_metadata, run_compare

__all__ = [
    "ControllerRun",
    "SegmentMetrics",
    "controller_metadata",
    "markdown_table",
    "run_compare",
    "segment_metrics",
    "still_section",
    "write_csv",
    "write_figure",
    "write_markdown",
]
