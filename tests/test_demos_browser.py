"""The Demonstrations folder (``serve --collect DIR``, issue 28) in a real headless
Chromium: three episodes collected from the page (save, discard, mark failed); the
dataset then holds the saved one, whose frames equal the CSV export of its recording,
and the robot was reset between episodes."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import served_app
from test_app_browser import (  # noqa: F401 (launch: a fixture)
    SMALL,
    _dismiss_notifications,
    _open,
    _wait_until,
    launch,
)

from mmteleop.runtime.commands import SetTarget

pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("pandas")

from test_dataset import load_with_lerobot  # noqa: E402

from mmteleop.io.export import export_csv  # noqa: E402
from mmteleop.io.recording import read_recording  # noqa: E402
from mmteleop.runtime.demonstrations import CollectOptions  # noqa: E402


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    options = CollectOptions(tmp_path / "demos", "reach the box")
    with served_app(tmp_path, collect=options, loop_process=True) as app:  # as serve does
        yield app


def _episode(page: Any, app: Any, outcome_button: str, n: int, steps: int,
             target: Any = None) -> None:
    page.get_by_role("button", name="Start episode").click()
    assert _wait_until(lambda: app.loop.status().recording and app.demos.recording, timeout=30.0)
    if target is not None:  # as the operator's drag would
        app.loop.call(SetTarget(target))
    assert _wait_until(lambda: app.loop.status().recording_status.n_written > steps, timeout=60.0)
    button = page.get_by_role("button", name=outcome_button)
    assert _wait_until(button.is_enabled, timeout=30.0)
    button.click()
    assert _wait_until(lambda: len(app.demos.collection.entries) == n, timeout=60.0)
    assert _wait_until(lambda: page.get_by_role("button", name="Start episode").is_enabled(),
                       timeout=30.0)


def test_three_episodes_from_the_page(launch: Any, app: Any, tmp_path: Path) -> None:  # noqa: F811
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    _dismiss_notifications(page, wait=5.0)
    home = np.array(app.loop.latest.base)
    moved = np.array(app.loop.latest.p_world_ee) + [0.3, 0.2, 0.0]
    _episode(page, app, "Save (success)", 1, 200, target=moved)
    _episode(page, app, "Discard", 2, 60)
    _episode(page, app, "Mark failed", 3, 60)
    page.get_by_text("Episodes: 3 (1 saved, 1 failed, 1 discarded)").first.wait_for(
        timeout=30_000)

    root = tmp_path / "demos"
    entries = app.demos.collection.entries
    assert [e.info.outcome for e in entries] == ["success", "discarded", "failed"]
    assert sorted(p.name for p in (root / "episodes").glob("*.mcap")) == [
        f"episode-00000{i}.mcap" for i in range(3)]  # every episode kept
    info = json.loads((root / "lerobot" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1 and info["total_frames"] == entries[0].frames
    rec0, rec1 = (read_recording(root / "episodes" / e.file) for e in entries[:2])
    assert rec0.metadata["episode"]["task"] == "reach the box"
    assert rec0.metadata["episode"]["input_device"] == "page"
    assert np.abs(np.array(rec0.states[-1].base) - home).max() > 1e-3  # it drove
    np.testing.assert_allclose(rec1.states[0].base, home, atol=1e-9)  # reset in between

    # The dataset's frames are the CSV export of the saved episode at 50 fps.
    rows = list(csv.DictReader(export_csv(rec0, tmp_path / "e0.csv").open()))
    table = pq.read_table(root / "lerobot" / "data" / "chunk-000" / "file-000.parquet")
    state = np.array(table.column("observation.state").to_pylist(), dtype=np.float32)
    steps_per_frame = round(1 / 50 / app.loop.dt)
    assert len(state) == (len(rows) - 1) // steps_per_frame + 1
    names = ["base_x", "base_y", "base_phi", *(f"q{i}" for i in range(1, 9))]
    for f in (0, 1, len(state) // 2, len(state) - 1):
        row = rows[f * steps_per_frame]
        assert (state[f] == np.float32([float(row[k]) for k in names])).all(), f
    page.close()
    loaded = load_with_lerobot(root / "lerobot", len(state) - 1)  # None: no lerobot here
    if loaded is not None:  # LeRobot's own loader: 1 episode, its frames, the same values
        assert loaded["episodes"] == 1 and loaded["frames"] == len(state)
        assert (np.float32(loaded["state"]) == state[-1]).all()
