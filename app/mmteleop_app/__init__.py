"""The browser front-ends of mmteleop (viser): live teleoperation
(:mod:`mmteleop_app.teleop`) and replay of recordings (:mod:`mmteleop_app.replay`).

In the repository this package is the folder ``app/mmteleop_app``; it is installed
under the name ``mmteleop_app``.
"""

from __future__ import annotations
