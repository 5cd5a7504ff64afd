"""Display flow control: a browser that cannot keep up gets fewer, fresher frames
instead of a backlog.

viser writes each update to every browser as fast as the network takes it; a browser
whose main thread is slower than the stream (software rendering, a throttled laptop)
queues the messages and falls ever further behind (issue 16.9: 168 s after four
minutes). Here each browser acknowledges what it has shown: with its controls the
display thread queues a request (:func:`~mmteleop_app._viser_private.request_ack`), which
the browser answers once it has handled every message before it. While a request is
unanswered for longer than its threshold (:data:`LAG_SECONDS`), that browser's share
of the shared scene and charts is held back
(:func:`~mmteleop_app._viser_private.gate_broadcast`) and its own controls are not
synced; viser's buffer meanwhile keeps only the newest state of each node and chart,
which is what the browser gets when it answers. A browser that keeps up answers within
a frame and is never held.

A client that has never answered (a script speaking viser's protocol without
acknowledging) is never held: it gets the stream as before.
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from dataclasses import dataclass, field

import viser

from ._viser_private import gate_broadcast, on_ack, request_ack

LAG_SECONDS = (0.25, 2.0)
"""Least and most time a display acknowledgement may be outstanding before the
browser's updates are held back [s]; in between, :data:`LAG_FACTOR` times the
browser's median round trip over its last :data:`LAG_ANSWERS` answers."""
LAG_FACTOR = 1.5
"""A browser that draws a frame every T seconds answers within about T: holding it
back sooner would only make what it shows older (it shows what it has at each frame),
so the threshold follows its own pace, up to the cap that bounds its backlog."""
LAG_ANSWERS = 20
"""Answers over which a browser's typical round trip is taken."""
MAX_CLIENTS = 10_000
"""Most clients whose acknowledgements are kept (the oldest ids go first)."""
POLL_SECONDS = 0.02
"""How often a held-back browser's stream checks whether it answered [s]."""


@dataclass
class _Client:
    """The acknowledgement state of one browser (guarded by :attr:`DisplayFlow._lock`)."""

    request: str | None = None  # the outstanding request
    sent: float = 0.0  # when it was queued [s, monotonic]
    answers: int = 0
    held: int = 0  # windows held back so far
    threshold: float = LAG_SECONDS[0]  # hold after this long without an answer [s]
    delays: list[float] = field(default_factory=list)  # round trips, newest last


class DisplayFlow:
    """Per-browser flow control of a viser server's updates.

    Args:
        server: The viser server (install before clients connect).
        lag: Least and most hold threshold [s] (:data:`LAG_SECONDS`).
        enabled: False: acknowledgements are still measured, nothing is held back.
    """

    def __init__(self, server: viser.ViserServer,
                 lag: tuple[float, float] = LAG_SECONDS, enabled: bool = True) -> None:
        self.lag = (float(lag[0]), float(lag[1]))
        self._lock = threading.Lock()
        self._clients: dict[int, _Client] = {}
        self.held_total = 0
        """Windows of the shared stream held back so far, from every client."""
        self.installed = on_ack(server, self._answered) and (
            not enabled or gate_broadcast(server, self._wait))
        self.enabled = enabled and self.installed

    def request(self, client: viser.ClientHandle) -> None:
        """Queue an acknowledgement request to ``client`` unless one is outstanding
        (call in the display thread, after the client's updates of this frame)."""
        if not self.installed:
            return
        cid = client.client_id
        with self._lock:
            state = self._clients.setdefault(cid, _Client())
            while len(self._clients) > MAX_CLIENTS:  # ids of clients that raced away
                del self._clients[next(iter(self._clients))]
            if state.request is not None:
                return
            state.request = uuid.uuid4().hex
            state.sent = time.monotonic()
            request = state.request
        request_ack(client, request)

    def lagging(self, client_id: int) -> bool:
        """True if ``client_id`` acknowledges (it answered before) and its request
        has been outstanding for longer than its threshold (:meth:`threshold`):
        hold its updates back."""
        if not self.enabled:
            return False
        with self._lock:
            state = self._clients.get(client_id)
            return (state is not None and state.answers > 0 and state.request is not None
                    and time.monotonic() - state.sent > state.threshold)

    def threshold(self, client_id: int) -> float:
        """How long ``client_id``'s request may be outstanding before it is held [s]."""
        with self._lock:
            state = self._clients.get(client_id)
            return state.threshold if state is not None else self.lag[1]

    def forget(self, client_id: int) -> None:
        """Drop a client that left."""
        with self._lock:
            self._clients.pop(client_id, None)

    def delays(self, client_id: int) -> list[float]:
        """The round trips [s] of ``client_id``'s answered requests (the last 1000)."""
        with self._lock:
            state = self._clients.get(client_id)
            return list(state.delays) if state is not None else []

    def held(self, client_id: int) -> int:
        """Windows of the shared stream held back from ``client_id`` so far."""
        with self._lock:
            state = self._clients.get(client_id)
            return state.held if state is not None else 0

    def _answered(self, client_id: int, request: str) -> None:
        now = time.monotonic()
        with self._lock:
            state = self._clients.get(client_id)
            if state is None or state.request != request:
                return
            state.request = None
            state.answers += 1
            state.delays.append(now - state.sent)
            del state.delays[:-1000]
            typical = sorted(state.delays[-LAG_ANSWERS:])[len(state.delays[-LAG_ANSWERS:]) // 2]
            state.threshold = min(self.lag[1], max(self.lag[0], LAG_FACTOR * typical))

    async def _wait(self, client_id: int) -> None:
        """Return once ``client_id``'s next window may go (viser's event loop)."""
        if not self.lagging(client_id):
            return
        with self._lock:
            state = self._clients.get(client_id)
            if state is not None:
                state.held += 1
            self.held_total += 1
        while self.lagging(client_id):
            await asyncio.sleep(POLL_SECONDS)


CLOCK_ID = "mmteleop-display-clock"
"""DOM id of the hidden display clock (:func:`add_display_clock`)."""


def clock_html(t: float) -> str:
    """The display clock's content at server time ``t`` [s, monotonic]."""
    return f'<span id="{CLOCK_ID}" data-t="{t:.4f}" hidden></span>'


def add_display_clock(server: viser.ViserServer) -> viser.GuiHtmlHandle:
    """A hidden element of the shared GUI that the page updates with the server's clock
    every frame: a browser shows the time of the newest frame it has handled, so
    ``time.monotonic() - data-t`` is how far behind it is [s] (tests, the bench)."""
    return server.gui.add_html(clock_html(time.monotonic()), order=10_000)
