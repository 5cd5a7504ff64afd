"""The live charts' messages (:mod:`mmteleop_app.plots`): a chart's series never reach
a browser without the data they need, and its x axis never needs new scales.

Independent truth: uPlot (the browser's chart) throws on a series without a data array
and then never draws again (seen in Chromium: the legend listed the ghost, its line never
appeared). viser's broadcast keeps only the newest message of each kind and moves it to
the end of the queue, so a slow browser can miss the data sent just before new series.
The only safe message is one that carries the new series with their data. And a chart
whose x scale is automatic loses it at its next change of scales (seen in Chromium on viser
1.1.1: the axis froze on a second of past time), while new scales rebuild the chart; so the
x axis is the time before the newest sample, on a fixed range.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import viser
from test_app_browser import _free_port

from mmteleop.runtime import ControlLoop
from mmteleop.runtime.commands import AddGhost, SetTarget
from mmteleop.sim.scenario import PAPER_TARGET_1


@pytest.fixture()
def server() -> Any:
    srv = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    yield srv
    srv.stop()


def _capture(server: viser.ViserServer) -> list[Any]:
    """Every GUI update message the server queues from now on."""
    from viser._messages import GuiUpdateMessage

    sent: list[Any] = []
    iface = server.gui._websock_interface
    queue = iface.queue_message

    def watch(message: Any) -> None:
        if isinstance(message, GuiUpdateMessage):
            sent.append(message)
        queue(message)

    iface.queue_message = watch  # type: ignore[method-assign]
    return sent


def test_new_series_travel_with_their_data(server: viser.ViserServer) -> None:
    from mmteleop_app.ghost_plots import ghost_overlay
    from mmteleop_app.plots import PlotPanel

    loop = ControlLoop(rate=200.0)
    loop.call(SetTarget(np.array(PAPER_TARGET_1)))
    loop.ghosts.budget = 1e9
    panel = PlotPanel(server.gui, window=0.5)
    panel.overlay = ghost_overlay(
        lambda: [(name, hist) for name, _, hist in loop.ghosts.snapshots()])
    sent = _capture(server)
    uuids = {h._impl.uuid for h in panel.handles}

    def run(steps: int) -> None:
        for _ in range(steps):
            loop.step_once()
            if loop.history.snapshot().t.size % 5 == 0:
                panel.update(loop.history.snapshot())

    run(50)
    loop.call(AddGhost("exact-pinv"))
    run(50)
    loop.call(AddGhost("weighted"))
    run(50)
    assert loop.ghosts.remove("exact-pinv")
    run(50)

    mine = [m for m in sent if m.uuid in uuids]
    with_series = [m for m in mine if "series" in m.updates]
    # Five charts, four with ghost series: added, a second, then fewer.
    assert len(with_series) >= 3 * 4
    counts = set()
    for m in with_series:
        assert "data" in m.updates, "series sent without their data"
        assert len(m.updates["series"]) == len(m.updates["data"])
        counts.add(len(m.updates["series"]))
    assert len(counts) >= 3  # the series really changed in number
    # Each chart's stored props (what a browser that connects later gets) agree too.
    for h in panel.handles:
        assert len(h._impl.props.series) == len(h._impl.props.data)
    # Data-only messages match the series last sent with them.
    last: dict[str, int] = {}
    for m in mine:
        if "series" in m.updates:
            last[m.uuid] = len(m.updates["series"])
        if "data" in m.updates and m.uuid in last:
            assert len(m.updates["data"]) == last[m.uuid]
    # The x axis is the time before the newest sample, on a fixed range: every data
    # message ends at 0 and spans the loop's history; scales (x fixed at [-window, 0],
    # never uPlot's automatic range) go only with a new y range, not with every update.
    datas = [m for m in mine if "data" in m.updates]
    with_scales = [m for m in datas if "scales" in m.updates]
    for m in datas:
        x = np.asarray(m.updates["data"][0], dtype=float)
        assert x[-1] == 0.0 and np.all(np.diff(x) >= 0.0) and x[0] <= 0.0
    for m in with_scales:
        x_scale = m.updates["scales"]["x"]
        assert x_scale.get("auto") is False and tuple(x_scale["range"]) == (-panel.window, 0.0)
    assert 0 < len(with_scales) < len(datas) / 2
    # A chart's messages span at least the window once it has filled (0.5 s here).
    spans = [-float(np.asarray(m.updates["data"][0])[0]) for m in datas]
    assert max(spans) >= panel.window
