"""Browser front-ends (viser): live teleoperation (:mod:`.teleop`) and replay of
recordings (:mod:`.replay`), sharing the 3D scene (:mod:`.scene`) and the charts
(:mod:`.plots`). ``teleop_app`` and ``replay_app`` are compatibility shims."""

from __future__ import annotations
