"""The browser front-ends of mmteleop (viser): live teleoperation
(:mod:`mmteleop_app.teleop`) and replay of recordings (:mod:`mmteleop_app.replay`),
sharing the 3D scene (:mod:`mmteleop_app.scene`) and the charts
(:mod:`mmteleop_app.plots`).

In the repository this package is the folder ``app/mmteleop_app``; it is installed
under the name ``mmteleop_app``.
"""

from __future__ import annotations
