"""Browser front-ends (viser): live teleoperation (:mod:`app.teleop_app`) and replay
of recordings (:mod:`app.replay_app`)."""

from __future__ import annotations
