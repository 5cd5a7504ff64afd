"""The page with the control loop in a process of its own (issue 17), end to end in a
real (headless) Chromium: gizmo, ε, record, download; then the loop's process killed."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import served_app
from test_app_browser import (  # noqa: F401 (launch: a fixture)
    EPS_LABEL,
    SMALL,
    _dismiss_notifications,
    _eps_input,
    _open,
    _row,
    _type,
    _wait_until,
    launch,
)
from test_page_browser import drag_the_gizmo

from mmteleop.io.recording import read_recording
from mmteleop.runtime import RemoteLoop


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path, loop_process=True) as app:
        assert isinstance(app.loop, RemoteLoop) and app.loop.running
        yield app


def test_the_gizmo_drives_a_loop_in_its_own_process(launch: Any, app: Any) -> None:  # noqa: F811
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    drag_the_gizmo(app, page)
    page.close()


def test_eps_record_download_then_the_loop_process_dies(
        launch: Any, app: Any, tmp_path: Path) -> None:  # noqa: F811
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    _dismiss_notifications(page, wait=5.0)
    _type(_eps_input(page), 0.7)
    assert _wait_until(lambda: app.loop.status().command.eps == pytest.approx(0.7))
    assert _wait_until(lambda: app.loop.latest.eps == pytest.approx(0.7))  # stepped with it

    # Record from the page: the file is written by the loop's process.
    page.get_by_role("button", name="Start recording").click()
    assert _wait_until(lambda: app.loop.status().recording, timeout=30.0)
    path = app.loop.status().recording_status.path
    assert _wait_until(lambda: app.loop.status().recording_status.n_written > 400, timeout=60.0)
    page.get_by_role("button", name="Stop recording").click()
    assert _wait_until(lambda: not app.loop.status().recording, timeout=30.0)
    rec = read_recording(path)
    assert not rec.truncated and len(rec.states) > 400
    t = np.array([s.t for s in rec.states])
    np.testing.assert_allclose(np.diff(t), app.loop.dt, atol=1e-9)  # every step
    assert all(s.eps == pytest.approx(0.7) for s in rec.states)

    # Download it: the browser gets the very bytes the loop's process wrote.
    button = page.get_by_role("button", name="Download last recording")
    assert _wait_until(button.is_enabled, timeout=30.0)
    with page.expect_download(timeout=120_000) as info:
        button.click()
    saved = tmp_path / "downloaded.mcap"
    info.value.save_as(saved)
    assert saved.read_bytes() == Path(path).read_bytes()

    # The loop's process dies: the page says so at once, and nobody operates any more.
    _dismiss_notifications(page)
    os.kill(app.loop.process.pid, signal.SIGKILL)
    assert _wait_until(lambda: app.loop.gone is not None, timeout=10.0)
    page.get_by_text("Control loop stopped").first.wait_for(timeout=30_000)
    page.locator(".mantine-Notification-root", has_text="exit code -9").first.wait_for(
        timeout=30_000)
    assert _wait_until(lambda: app.seat.operator is None)
    thumb = _row(page, EPS_LABEL).locator("[role=slider]").first  # ε's slider disabled
    assert _wait_until(lambda: thumb.get_attribute("aria-disabled") == "true", timeout=30.0)
    page.close()
