"""mmteleop_app.teleop: the live app's own settings (a viser server, no browser)."""

from __future__ import annotations

import socket


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_app_runs_its_loop_as_asked() -> None:
    """``realtime=False`` (``mmteleop serve --no-realtime``): a normally scheduled
    control thread, and the status panel says how it is scheduled."""
    import time

    from mmteleop_app.teleop import TeleopApp

    app = TeleopApp(host="127.0.0.1", port=_free_port(), rate=200.0, realtime=False)
    try:
        deadline = time.monotonic() + 5.0
        while app.loop.step_count < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert app.loop.scheduling == "normal"
        assert not app.loop.realtime
    finally:
        app.close()
