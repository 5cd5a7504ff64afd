"""``mmteleop bench``: how fast the controller, the loop and the served app run.

:mod:`~mmteleop.bench.report` runs the sections and formats the report;
:mod:`~mmteleop.bench.cases` is what is timed; :mod:`~mmteleop.bench.timing` the clock
and the statistics; :mod:`~mmteleop.bench.viewers` the headless viewer process of the
served phase, which itself is :mod:`mmteleop_app.served_bench` (it needs viser: the
command line hands it in as :class:`~mmteleop.bench.served.ServedPhases`).
"""

from __future__ import annotations

from mmteleop.bench.report import BenchConfig, format_report, main, run_bench
from mmteleop.bench.served import ServedPhases
from mmteleop.bench.timing import rss_bytes, summarise_ns
from mmteleop.bench.viewers import VIEWER_CAMERA_MESSAGE, VIEWER_CODE, viewer_main

__all__ = [
    "VIEWER_CAMERA_MESSAGE",
    "VIEWER_CODE",
    "BenchConfig",
    "ServedPhases",
    "format_report",
    "main",
    "rss_bytes",
    "run_bench",
    "summarise_ns",
    "viewer_main",
]
