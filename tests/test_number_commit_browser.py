"""The operator's number boxes in a real (headless) Chromium commit only on Enter, on
leaving the box or on its spinner arrows, never half-typed (issue 25, item 2); the
target box parses what is typed, exponents included, and the loop keeps the target
within its leash (item 1). Helpers and launch flags: test_app_browser."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import served_app
from test_app_browser import (
    SMALL,
    _eps_input,
    _open,
    _reads,
    _target_inputs,
    _wait_until,
    launch,  # noqa: F401 - the fixture
)

from mmteleop.runtime.commands import SetEps, SetTarget


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path) as app:
        yield app


def _spy(loop: Any, name: str) -> list[Any]:
    """Record the first value of every call of the loop's setter ``inputs.<name>`` (what
    the loop received from the page)."""
    calls: list[Any] = []
    loop = loop.inputs
    setter = getattr(loop, name)

    def spy(*args: Any, **kwargs: Any) -> Any:
        calls.append(args[0])
        return setter(*args, **kwargs)

    setattr(loop, name, spy)
    return calls


def _retype(box: Any, keys: str) -> None:
    """Clear ``box`` and type ``keys`` one key at a time, as a person does."""
    box.focus()
    box.press("Control+a")
    box.press("Backspace")
    box.press_sequentially(keys, delay=80)


def test_eps_box_commits_on_enter_and_blur_only(launch: Any, app: Any) -> None:  # noqa: F811
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    box = _eps_input(page)
    app.loop.call(SetEps(0.7))
    assert _wait_until(lambda: _reads(box, 0.7))  # the page shows the loop's value
    calls = _spy(app.loop, "set_eps")
    _retype(box, "0.8")  # on the way: "", "0", "0." — none of them is sent
    # Typing alone sends nothing, however long one waits: the loop still runs 0.7.
    assert _reads(box, 0.8) and calls == [] and app.loop.status().command.eps == 0.7
    box.press("Enter")
    assert _wait_until(lambda: app.loop.status().command.eps == pytest.approx(0.8))
    # Leaving the box commits too.
    _retype(box, "0.25")
    box.press("Tab")
    assert _wait_until(lambda: app.loop.status().command.eps == pytest.approx(0.25))
    assert calls == [pytest.approx(0.8), pytest.approx(0.25)], calls
    assert 0.0 not in calls
    page.close()


def test_target_box_commits_whole_numbers_and_keeps_the_leash(
    launch: Any, app: Any  # noqa: F811
) -> None:
    page = _open(launch(), app.port, SMALL)
    assert _wait_until(lambda: app.seat.operator is not None)
    x_box = _target_inputs(page).nth(0)
    ee = np.array(app.loop.latest.p_world_ee, float)
    start = ee.copy()
    start[0] += 0.4
    app.loop.call(SetTarget(start))
    assert _wait_until(lambda: _reads(x_box, float(start[0]), 1e-3))
    calls = _spy(app.loop, "set_target")
    want = round(float(ee[0]) + 0.2, 2)
    _retype(x_box, f"{want:.2f}")  # "", then the digits one by one: none sent
    assert calls == []
    x_box.press("Enter")
    assert _wait_until(lambda: app.loop.status().command.p_world_target[0] == pytest.approx(want))
    assert len(calls) == 1 and np.asarray(calls[0], float)[0] == pytest.approx(want)
    # "1e9" is a billion metres, not 19: the leash keeps it within its radius of the
    # end effector, and the operator is told once.
    leash = app.loop.status().limits.leash
    _retype(x_box, "1e9")
    x_box.press("Enter")
    assert _wait_until(lambda: len(calls) == 2)
    assert np.asarray(calls[1], float)[0] == 1e9
    held = np.array(app.loop.status().command.p_world_target, float)
    ee_now = np.array(app.loop.latest.p_world_ee, float)
    assert np.linalg.norm(held - ee_now) <= leash.radius + 0.1  # (the robot moves on)
    assert held[0] < 19.0
    page.get_by_text("Target kept within reach").first.wait_for(timeout=60_000)
    assert _wait_until(lambda: _reads(x_box, float(held[0]), 2e-3))
    page.close()
