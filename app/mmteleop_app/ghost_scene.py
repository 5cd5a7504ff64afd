"""The ghost robots in the 3D scene: translucent copies of the robot, each its own
colour and labelled with its controller, posed from the loop's ghosts
(:class:`mmteleop.runtime.GhostSet`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import viser
from viser.extras import ViserUrdf

from mmteleop.state import StepState

from .scene import POSE_TOLERANCE, Pace, UrdfPoser, load_urdf, no_pace

GHOST_RGB = ((214, 39, 200), (23, 160, 150))
"""Colour of ghost 1 (magenta) and ghost 2 (teal), also their dashed plot lines."""
GHOST_OPACITY = 0.4
LABEL_HEIGHT = 1.35
"""Height of a ghost's label above the ground [m]."""


def ghost_hex(slot: int) -> str:
    """Ghost ``slot``'s colour as ``#rrggbb`` (for the plots and the page's text)."""
    r, g, b = GHOST_RGB[slot % len(GHOST_RGB)]
    return f"#{r:02x}{g:02x}{b:02x}"


class _Slot:
    """One ghost's robot and label in the scene (built on first use)."""

    def __init__(self, server: viser.ViserServer, urdf_path: Path, cfg_index: np.ndarray,
                 slot: int) -> None:
        rgb = GHOST_RGB[slot % len(GHOST_RGB)]
        urdf = load_urdf(urdf_path)
        self.robot = ViserUrdf(
            server, urdf_or_path=urdf, root_node_name=f"/ghosts/{slot}",
            mesh_color_override=(rgb[0] / 255, rgb[1] / 255, rgb[2] / 255, GHOST_OPACITY),
        )
        self._cfg_index = cfg_index
        self.poser = UrdfPoser(self.robot, urdf, np.zeros(len(cfg_index)))
        self.label = server.scene.add_label(f"/ghost_labels/{slot}", "ghost",
                                            position=(0.0, 0.0, LABEL_HEIGHT),
                                            font_screen_scale=0.8)
        self.name: str | None = None
        self._label_xy = np.zeros(2)
        self.shown = True

    def show(self, name: str | None) -> None:
        """Show it labelled ``name``, or hide it (None)."""
        if name != self.name:
            self.name = name
            if name is not None:
                self.label.text = f"ghost: {name}"
        visible = name is not None
        if visible != self.shown:
            self.shown = visible
            self.robot.show_visual = visible
            self.label.visible = visible

    def pose(self, state: StepState, pace: Pace) -> None:
        """Pose it at ``state``'s configuration and put its label above its platform."""
        cfg = np.concatenate([state.base, state.q])
        self.poser.update(cfg[self._cfg_index], pace)
        xy = np.asarray(state.base[:2], dtype=float)
        if float(np.max(np.abs(xy - self._label_xy))) > POSE_TOLERANCE:
            self._label_xy = xy.copy()
            self.label.position = (float(xy[0]), float(xy[1]), LABEL_HEIGHT)


class GhostScene:
    """Up to ``len(GHOST_RGB)`` ghost robots, each built the first time it is needed.

    Args:
        server: The viser server (scene shared by all clients).
        urdf_path: URDF of the robot.
        joint_names: Names of the 11 configuration entries ``[x, y, phi, q1..q8]``.
    """

    def __init__(self, server: viser.ViserServer, urdf_path: Path,
                 joint_names: Sequence[str]) -> None:
        self.server = server
        self.urdf_path = Path(urdf_path)
        names = list(joint_names)
        urdf = load_urdf(self.urdf_path)
        self._cfg_index = np.array([names.index(n) for n in urdf.actuated_joint_names])
        self._slots: list[_Slot] = []
        self.pace: Pace = no_pace
        """Called between the pieces of an update (the live app yields to the loop)."""

    @property
    def drawn(self) -> list[str]:
        """Names of the ghosts drawn now, by slot."""
        return [s.name for s in self._slots if s.name is not None and s.shown]

    def update(self, ghosts: Sequence[tuple[str, StepState]]) -> None:
        """Show these ghosts (name and latest state), in this order; hide the others.
        Call inside ``server.atomic()``."""
        while len(self._slots) < min(len(ghosts), len(GHOST_RGB)):
            self.pace()
            self._slots.append(_Slot(self.server, self.urdf_path, self._cfg_index,
                                     len(self._slots)))
        for k, slot in enumerate(self._slots):
            if k < len(ghosts):
                name, state = ghosts[k]
                slot.show(name)
                slot.pose(state, self.pace)
            else:
                slot.show(None)
