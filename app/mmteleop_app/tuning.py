"""Process tuning of the served app, so that the control thread keeps its deadlines
while sharing the GIL with viser and the display thread.

* :data:`SWITCH_INTERVAL`: how long a thread that wants the GIL waits for its holder;
* :func:`freeze_heap`: what is built at start is exempt from cyclic garbage collection;
* :func:`warm_icons`: the page's icons are read before the loop runs;
* :data:`PIECE_SECONDS`, :data:`FLUSH_SECONDS`: how the display thread paces itself
  around the loop's steps (:meth:`~mmteleop.runtime.loop.ControlLoop.yield_to_step`).
"""

from __future__ import annotations

import gc
import sys

import viser

from ._viser_private import warm_icons as _warm

PIECE_SECONDS = 1.5e-4
"""About the longest a piece of a display update holds the GIL [s]: a piece starts only
if it ends before the control thread wakes up (:meth:`ControlLoop.yield_to_step`)."""
FLUSH_SECONDS = 6e-4
"""What a display frame leaves viser's event loop before the next step [s]: the frame's
messages are released right after a step, so that serialising and sending them to every
browser (the event loop holds the GIL for that) mostly happens between two steps."""

SWITCH_INTERVAL = 5e-4
"""``sys.setswitchinterval`` while the app serves [s] (Python's default: 5 ms).

A thread that wants the GIL asks its holder to let go after this long. The control
thread wakes at the control rate and finds the GIL held by the display thread or
viser's event loop whenever they are busy; every such wake-up waits up to this long
(plus the holder's way to its next bytecode boundary) before the step can start.
Shorter intervals were not better on the served bench and much shorter ones worse
(GIL churn); they also switch threads inside viser's thread-unsafe
``asyncio.Event.set`` from other threads more often (a ``RuntimeError: deque mutated
during iteration`` was seen once in CI), so this one stays."""

PAGE_ICONS = (
    viser.Icon.HAND_STOP, viser.Icon.HAND_OFF, viser.Icon.TARGET, viser.Icon.PLAYER_PAUSE,
    viser.Icon.PLAYER_PLAY, viser.Icon.REFRESH, viser.Icon.MOVIE, viser.Icon.PLAYER_RECORD,
    viser.Icon.PLAYER_STOP, viser.Icon.DOWNLOAD, viser.Icon.CHART_LINE,
)
"""The icons of the live page."""


def shorten_switch_interval() -> float:
    """Set ``sys.setswitchinterval`` to at most :data:`SWITCH_INTERVAL`; returns the
    previous interval [s] (to restore with ``sys.setswitchinterval``)."""
    previous = sys.getswitchinterval()
    sys.setswitchinterval(min(previous, SWITCH_INTERVAL))
    return previous


def freeze_heap() -> None:
    """Exempt everything built so far (viser, meshes, models) from Python's cyclic
    garbage collector.

    A full collection walks every tracked object with the GIL held, during which the
    control thread cannot run (deadlines dropped each time). Frozen objects are still
    freed by reference counting; only cycles among them would stay (the app keeps
    them anyway).
    """
    gc.collect()
    gc.freeze()


def warm_icons() -> None:
    """Read the page's icons once, before the control loop starts.

    viser reads an icon by opening its icon archive (cached per name). Left to the
    first browser, that is GIL-holding work while the loop runs, repeated by every
    browser that connects at the same time (the cache does not lock).
    """
    _warm(PAGE_ICONS)
