"""A scripted master device: the target circles in the horizontal plane, ε breathes.

Run it with the page::

    mmteleop serve --master examples/circle_master.py

Any object with ``name``, ``rate`` and ``read() -> MasterSample`` is a master device
(``mmteleop.MasterInput``); ``serve`` calls ``make_master()`` of the script once and then
``read()`` on a thread of its own at ``rate`` Hz. Values are fractions of the speeds of
``serve --input-map`` (default 0.25 m/s at full deflection), in the camera's view frame
(x right, y forward, z up) unless ``frame="world"``.
"""

from __future__ import annotations

import math
import time

from mmteleop import MasterSample


class CircleMaster:
    """Velocities of a circle of period ``period`` [s]; the dead-man is held for
    ``drive`` seconds, then released for ``rest`` seconds (the target holds)."""

    name = "circle (examples/circle_master.py)"
    rate = 50.0

    def __init__(self, period: float = 8.0, drive: float = 16.0, rest: float = 4.0) -> None:
        self.period, self.drive, self.rest = period, drive, rest
        self.t0 = time.monotonic()

    def read(self) -> MasterSample:
        t = time.monotonic() - self.t0
        held = t % (self.drive + self.rest) < self.drive
        w = 2.0 * math.pi / self.period
        return MasterSample(
            linear=(0.6 * math.cos(w * t), 0.6 * math.sin(w * t), 0.0),
            eps=0.5 + 0.4 * math.sin(0.5 * w * t),  # absolute ε
            deadman=held, frame="world")


def make_master() -> CircleMaster:
    return CircleMaster()
