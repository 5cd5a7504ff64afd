"""The Device folder's speed boxes over viser's websocket (issue 27): what a browser (or
a crafted client) sends reaches only the operator's own integrator, clamped, with one
notice per bad value; a viewer's change is refused and its box put back."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _viser_ws import connect, served_app, uuid, wait_until


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path, realtime=False) as app:
        yield app


def _notices(view: Any) -> list[str]:
    seen: list[str] = []
    notify = view.notify
    view.notify = lambda title, body, color="red": (seen.append(title), notify(title, body,
                                                                               color))
    return seen


def test_speed_boxes_set_only_the_operators_integrator(app: Any) -> None:
    op, view = connect(app)
    assert wait_until(lambda: app.seat.is_operator(view.id))
    viewer, other = connect(app)
    told, other_told = _notices(view), _notices(other)
    settings = view.devices.integrator.settings
    boxes = view.devices.speed_boxes.boxes
    # NaN keeps the value in force exactly (the box shows it rounded: 45.8 °/s).
    op.gui_update(uuid(boxes["rotation_rate"]), float("nan"))
    assert wait_until(lambda: len(told) == 1 and boxes["rotation_rate"].value == 45.8)
    assert view.devices.integrator.settings == settings
    told.clear()
    op.gui_update(uuid(boxes["speed"]), 0.6)
    op.gui_update(uuid(boxes["rotation_rate"]), 180.0)
    op.gui_update(uuid(boxes["dead_zone"]), 0.2)
    assert wait_until(lambda: view.devices.integrator.settings.dead_zone == 0.2)
    now = view.devices.integrator.settings
    assert now.speed == 0.6 and now.rotation_rate == pytest.approx(math.pi)
    assert now.eps_rate == settings.eps_rate and not told
    # Out of range: clamped, one notice each; NaN: kept, with a notice (a string is
    # refused before, by the page's type check of every input).
    op.gui_update(uuid(boxes["speed"]), 50.0)
    assert wait_until(lambda: view.devices.integrator.settings.speed == 2.0)
    assert wait_until(lambda: len(told) == 1 and boxes["speed"].value == 2.0)
    op.gui_update(uuid(boxes["dead_zone"]), float("nan"))
    op.gui_update(uuid(boxes["rotation_rate"]), "fast")
    assert wait_until(lambda: len(told) == 2)
    assert view.devices.integrator.settings.dead_zone == 0.2
    assert view.devices.integrator.settings.rotation_rate == pytest.approx(math.pi)
    assert wait_until(lambda: boxes["dead_zone"].value == 0.2)
    assert wait_until(lambda: boxes["rotation_rate"].value == 180.0)
    # A viewer's change is refused (and it is told); its box shows the value in force.
    theirs = other.devices.speed_boxes.boxes["speed"]
    viewer.gui_update(uuid(theirs), 1.5)
    assert wait_until(lambda: other_told == ["Watching only"])
    assert wait_until(lambda: theirs.value == settings.speed)
    assert other.devices.integrator.settings.speed == settings.speed
    assert view.devices.integrator.settings.speed == 2.0
    op.close()
    viewer.close()
