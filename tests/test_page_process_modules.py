"""The page's process loads neither Pinocchio nor the compiled kernels (issue 23, item 4).

``mmteleop serve`` (the loop in a process of its own, the default) is started as a
command, a headless viewer waits for the live page's controls (so every per-browser
builder has run), then the test reads which shared libraries each process has mapped
(``/proc/PID/maps``): an import of Pinocchio maps ``libpinocchio*.so``, one of numba
maps its ``_helperlib`` and llvmlite. The page's process must map none of them; the
loop's process, which steps the robot, maps both (so the check itself can fail).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
from _procs import children
from _viser_ws import GuiWatcher, wait_until
from test_robots_served import _serve, _stop

HEAVY = re.compile(r"pinocchio|numba|llvmlite", re.IGNORECASE)
"""What an import of Pinocchio or of numba (the kernels' compiler) maps."""

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="reads /proc/PID/maps")


def heavy_libraries(pid: int) -> set[str]:
    """The files of Pinocchio, numba and llvmlite mapped into process ``pid``."""
    found = set()
    for line in Path(f"/proc/{pid}/maps").read_text().splitlines():
        parts = line.split(maxsplit=5)
        if len(parts) == 6 and HEAVY.search(parts[5]):
            found.add(Path(parts[5].strip()).name)
    return found


def test_the_pages_process_maps_neither_pinocchio_nor_numba(tmp_path: Path) -> None:
    port, proc = _serve("embedded", tmp_path)
    try:
        viewer = GuiWatcher(port)
        try:  # the live page's controls: the robot drawn, this browser's folders built
            assert wait_until(lambda: viewer.seen("'label': 'Start recording'"),
                              timeout=600.0), viewer.texts[-3:]
            page = heavy_libraries(proc.pid)
            loops = [pid for pid in children(proc.pid) if heavy_libraries(pid)]
        finally:
            viewer.close()
    finally:
        out = _stop(proc)
    assert proc.returncode == 0, out
    assert page == set(), page
    assert len(loops) == 1, out  # the loop's process: it does load them
