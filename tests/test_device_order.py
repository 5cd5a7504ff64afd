"""The target box set while the gamepad drives, over viser's websocket, with a loop that
answers late as the loop in a process of its own does (issue 27): the newest target wins
and the device carries on from it, never back on its old track.

The late loop applies the page's requests in the order submitted, each a fixed time
after its submit (longer than the device script's 60-ms period, so that a device value
is always on its way when the box's is sent): the order is what matters, not a race.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import connect, served_app, uuid, wait_until
from test_devices import _drive_until, _look, _send, _state

LATENCY = 0.1
"""How late the slow loop applies each request [s]."""


class LateLoop:
    """``submit`` of a loop that applies each request :data:`LATENCY` after it was
    submitted, in order (one worker thread)."""

    def __init__(self, submit: Callable[..., Future[Any]]) -> None:
        self.submit = submit
        self.queue: queue.Queue[Any] = queue.Queue()
        self.thread = threading.Thread(target=self._work, daemon=True)
        self.thread.start()

    def __call__(self, request: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        self.queue.put((time.monotonic() + LATENCY, request, fut))
        return fut

    def _work(self) -> None:
        while (item := self.queue.get()) is not None:
            due, request, fut = item
            time.sleep(max(0.0, due - time.monotonic()))  # the loop's own delay
            inner = self.submit(request)
            exc = inner.exception()
            if exc is None:
                fut.set_result(inner.result())
            else:
                fut.set_exception(exc)

    def close(self) -> None:
        self.queue.put(None)
        self.thread.join(5.0)


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path, realtime=False) as app:
        yield app


def test_the_box_set_while_driving_is_where_the_device_carries_on(app: Any) -> None:
    op, view = connect(app)
    late = LateLoop(view.requests._submit)
    try:
        assert wait_until(lambda: app.seat.operator == view.id)
        view.follow.enabled = False
        floor = _look(op, view, position=(-1.5, -2.0, 1.6), look_at=(0.6, 0.1, 0.7))
        assert floor[0] > 0.5  # driving forward increases x
        view.requests._submit = late

        def target() -> np.ndarray:
            return np.array(app.loop.status().command.p_world_target, float)

        push = _state([0.0, -1.0, 0.0, 0.0], lt=1.0)
        start = target()
        assert _drive_until(op, view, push, lambda: np.linalg.norm(target() - start) > 0.05)
        p = target()
        typed = [round(float(p[0]) - 0.3, 3), round(float(p[1]), 3), round(float(p[2]), 3)]
        op.gui_update(uuid(view.target), typed)
        # Still driving: the typed target is applied, then the device carries on from it.
        assert _drive_until(op, view, push, lambda: target()[0] < typed[0] + 0.1)
        highest = [float(target()[0])]

        def carried_on() -> bool:
            highest.append(float(target()[0]))
            return highest[-1] > typed[0] + 0.06

        assert _drive_until(op, view, push, carried_on)
        _send(op, view, _state([0.0, 0.0, 0.0, 0.0], lt=0.0))
        assert wait_until(lambda: not view.requests.busy("target"))
        final = target()
        assert max(highest) < typed[0] + 0.2, highest  # never back on the old track
        assert typed[0] + 0.06 < final[0] < typed[0] + 0.2
    finally:
        op.close()
        late.close()
