"""What the command line runs of the app: the library's one import of it (lazily, in
the commands that serve a page or draw with viser; issue 23, item 7).

``mmteleop serve``, ``replay``, ``export --html`` and the served phases of ``mmteleop
bench`` need viser; every other command never loads it. The import-linter contract of
``pyproject.toml`` allows ``mmteleop.cli -> mmteleop_app.entries`` and nothing else.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .html_export import export_html
from .page import tls_context
from .replay import replay
from .serving import serve

if TYPE_CHECKING:
    from mmteleop.bench import ServedPhases

__all__ = ["export_html", "replay", "serve", "served_phases", "tls_context"]


def served_phases() -> ServedPhases:
    """The bench's served phases (a viser server with headless viewers, a throttled
    browser, an operator's drag), handed to :func:`mmteleop.bench.main` (imported
    here: they build simulations, which ``serve``'s page never does: issue 23)."""
    from mmteleop.bench import ServedPhases

    from .browser_bench import throttled_browser
    from .drag_bench import drag_lag
    from .served_bench import served_loop

    return ServedPhases(served_loop=served_loop, throttled_browser=throttled_browser,
                        drag_lag=drag_lag)
