"""The episode actions' keys and gamepad buttons (``serve --collect``, issue 28) in a real
headless Chromium: one served page collects three episodes by keys and a stubbed
standard gamepad (Shift+N, Shift+Y: saved; Back+Start, Back+X: discarded; Shift+N,
Shift+M: failed); a key without Shift and a viewer's presses do nothing. The outcomes are
read back from disk: the saved episode is the dataset's only one, the others are on
disk only."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import connect, served_app, uuid
from test_app_browser import _wait_until, launch  # noqa: F401 (launch: a fixture)
from test_devices_browser import STUB_JS, _open_in

pytest.importorskip("pyarrow")
pytest.importorskip("pandas")

from mmteleop.io.recording import read_recording  # noqa: E402
from mmteleop.runtime.demonstrations import CollectOptions  # noqa: E402
from mmteleop_app.controls.demos import _KEY_ACTIONS  # noqa: E402

BACK, START, X, LT = 8, 9, 2, 6


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    options = CollectOptions(tmp_path / "demos", "reach the box")
    with served_app(tmp_path, realtime=False, collect=options) as app:
        yield app


def _pad(page: Any, *held: int, axes: tuple[float, ...] = (0, 0, 0, 0)) -> None:
    buttons = [1.0 if i in held else 0.0 for i in range(17)]
    page.evaluate(f"() => window.__setPad({list(axes)}, {buttons})")


def _recording(app: Any, steps: int = 40) -> None:
    """Wait until an episode records and has ``steps`` steps written."""
    assert _wait_until(lambda: app.demos.recording and app.loop.status().recording, 60.0)
    assert _wait_until(lambda: app.loop.status().recording_status.n_written > steps, 60.0)


def _finished(app: Any, n: int) -> None:
    """Wait until ``n`` episodes are written and the next may start."""
    assert _wait_until(lambda: len(app.demos.collection.entries) == n
                       and not app.demos.busy and not app.loop.status().recording, 60.0)


def test_episode_keys_and_buttons_collect_and_only_the_operators_count(
        launch: Any, app: Any, tmp_path: Path) -> None:  # noqa: F811
    context = launch().new_context(viewport={"width": 1600, "height": 1000})
    context.add_init_script(STUB_JS)
    page = _open_in(context.new_page(), app.port)
    assert _wait_until(lambda: app.seat.operator is not None and app.views)
    view = app.views[app.seat.operator]
    page.get_by_text("Shift + (N start").first.wait_for()  # the folder shows the keys
    page.evaluate("() => document.activeElement && document.activeElement.blur()")

    # N without Shift does nothing; Shift+Y with no episode is refused with a notice.
    page.keyboard.press("KeyN")
    page.keyboard.press("Shift+KeyY")
    page.get_by_text("Start one first (Shift + N").first.wait_for()  # the notice's body
    assert view.devices.presses == (0, 1, 0, 0) and not app.demos.recording

    page.keyboard.press("Shift+KeyN")  # start ...
    _recording(app)
    page.keyboard.press("Shift+KeyY")  # ... saved
    _finished(app, 1)

    _pad(page, BACK, START)  # the gamepad: hold Back, press Start ...
    _recording(app)
    held = app.loop.status().command.p_world_target.copy()
    _pad(page, LT, axes=(0, -1, 0, 0))  # ... drive (dead-man, stick forward) ...
    assert _wait_until(
        lambda: np.linalg.norm(app.loop.status().command.p_world_target - held) > 0.01)
    _pad(page)
    _pad(page, BACK)
    _pad(page, BACK, X)  # ... Back + X: discarded
    _finished(app, 2)
    _pad(page)

    page.keyboard.press("Shift+KeyN")
    _recording(app)
    page.keyboard.press("Shift+KeyM")  # marked failed
    _finished(app, 3)

    # A viewer's presses are ignored (a headless client sends what a viewer's page
    # would): they reach the server, and once the actions posted until then have run
    # (in order, on one thread), none has started an episode.
    watcher, other = connect(app)
    try:
        watcher.gui_update(uuid(other.devices.channel), json.dumps(
            {"g": None, "k": [], "h": 0, "e": [1, 0, 0, 0]}))
        assert _wait_until(lambda: other.devices.presses == (1, 0, 0, 0))
        _KEY_ACTIONS.submit(lambda: None).result(timeout=60)
        assert not app.demos.recording and len(app.demos.collection.entries) == 3
        assert other.devices.ignored >= 1
    finally:
        watcher.close()

    _on_disk(tmp_path / "demos")


def _on_disk(root: Path) -> None:
    """The three episodes' outcomes and devices, the ledger and the dataset."""
    names = [f"episode-00000{i}.mcap" for i in range(3)]
    assert sorted(p.name for p in (root / "episodes").iterdir()) == names  # no raw left
    outcomes = [read_recording(root / "episodes" / n).metadata["episode"]["outcome"]
                for n in names]
    assert outcomes == ["success", "discarded", "failed"]
    # what drove each: the episode keys are no driving; the second one's stick is
    devices = [read_recording(root / "episodes" / n).metadata["episode"]["input_device"]
               for n in names]
    assert devices == ["page", "page+gamepad", "page"]
    ledger = json.loads((root / "collection.json").read_text())
    assert [e["dataset_episode"] for e in ledger["episodes"]] == [0, None, None]
    info = json.loads((root / "lerobot" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1
    assert info["total_frames"] == ledger["episodes"][0]["frames"]
    assert info["mmteleop_collection"]["discarded"] == 1
    assert info["mmteleop_collection"]["failed"] == 1
