"""The ghost robots in the 3D scene: translucent copies of the robot, each its own
colour and labelled with its controller, posed from the loop's ghosts
(:class:`mmteleop.runtime.GhostSet`).

A ghost is drawn *behind* the robot (issue 25: after *Reset robot* the ghost, in the
robot's own pose, made the whole robot look magenta): only its meshes' back faces are
drawn, translucent and without shadows. Where a ghost coincides with the robot, its
back faces lie behind the robot's front faces and the depth test hides them: the robot
and its activation tints look as without the ghost. Where the ghost has moved away, one
translucent layer (its far side, seen from inside) shows it, over the robot only where
it is in front of it. Its label sits just above its own end effector and moves with it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import viser
from viser.extras import ViserUrdf

from mmteleop.io.urdf_meshes import load_robot_urdf
from mmteleop.robot.description import RobotDescription
from mmteleop.state import StepState

from ._viser_private import urdf_meshes
from .robot_scene import joint_map
from .scene import POSE_TOLERANCE, Pace, UrdfPoser, no_pace

GHOST_RGB = ((214, 39, 200), (23, 160, 150))
"""Colour of ghost 1 (magenta) and ghost 2 (teal), also their dashed plot lines."""
GHOST_OPACITY = 0.4
"""Opacity of a ghost's (back-face) meshes: the one layer drawn."""
LABEL_LIFT = 0.12
"""Height of ghost 1's label above its end effector [m] (the robot's "target" label
sits below the target, so the two do not cover each other when both have reached it)."""
LABEL_STEP = 0.08
"""... and of each next ghost's above the previous one's [m] (ghosts that reached the
same target keep readable labels)."""


def ghost_hex(slot: int) -> str:
    """Ghost ``slot``'s colour as ``#rrggbb`` (for the plots and the page's text)."""
    r, g, b = GHOST_RGB[slot % len(GHOST_RGB)]
    return f"#{r:02x}{g:02x}{b:02x}"


class _Slot:
    """One ghost's robot and label in the scene (built on first use).

    Any robot: the section joints take ``state.q``, the URDF's base joints (if it has
    them) ``state.base``; a URDF without base joints hangs under a frame that carries
    the base pose; locked joints sit at home (as :class:`.robot_scene.DescribedRobotScene`).
    """

    def __init__(self, server: viser.ViserServer, description: RobotDescription,
                 slot: int) -> None:
        rgb = GHOST_RGB[slot % len(GHOST_RGB)]
        urdf = load_robot_urdf(description)
        root = f"/ghosts/{slot}"
        self.description = description
        self.base_frame = server.scene.add_frame(root, show_axes=False)
        self.robot = ViserUrdf(
            server, urdf_or_path=urdf, root_node_name=root,
            mesh_color_override=(rgb[0] / 255, rgb[1] / 255, rgb[2] / 255, GHOST_OPACITY),
        )
        for mesh in urdf_meshes(self.robot):  # drawn behind the robot: module docstring
            mesh.side = "back"
            mesh.cast_shadow = False
            mesh.receive_shadow = False
        self._cfg, self._index, self._base_index = joint_map(
            self.robot.get_actuated_joint_names(), description)
        self._moves_frame = not self._base_index and description.base_kind != "fixed"
        self.poser = UrdfPoser(self.robot, urdf, self._cfg.copy())
        self._lift = np.array([0.0, 0.0, LABEL_LIFT + slot * LABEL_STEP])
        self.label = server.scene.add_label(f"/ghost_labels/{slot}", "ghost",
                                            position=self._lift, font_screen_scale=0.8)
        self.name: str | None = None
        self._label_at = np.zeros(3)
        self._base = np.zeros(3)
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
        """Pose it at ``state``'s configuration and put its label above its end
        effector."""
        cfg = self._cfg
        for i, k in self._index:
            cfg[i] = state.q[k]
        for i, k in self._base_index:
            cfg[i] = state.base[k]
        self.poser.update(cfg, pace)
        base = np.asarray(state.base, dtype=float)
        if self._moves_frame and float(np.max(np.abs(base - self._base))) > POSE_TOLERANCE:
            self._base = base.copy()
            half = 0.5 * float(base[2])
            self.base_frame.position = (float(base[0]), float(base[1]), 0.0)
            self.base_frame.wxyz = (math.cos(half), 0.0, 0.0, math.sin(half))
        at = np.asarray(state.p_world_ee, dtype=float) + self._lift
        if float(np.max(np.abs(at - self._label_at))) > POSE_TOLERANCE:
            self._label_at = at
            self.label.position = (float(at[0]), float(at[1]), float(at[2]))


class GhostScene:
    """Up to ``len(GHOST_RGB)`` ghost robots, each built the first time it is needed.

    Args:
        server: The viser server (scene shared by all clients).
        description: The robot (the ghosts run the robot's own description).
    """

    def __init__(self, server: viser.ViserServer, description: RobotDescription) -> None:
        self.server = server
        self.description = description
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
            self._slots.append(_Slot(self.server, self.description, len(self._slots)))
        for k, slot in enumerate(self._slots):
            if k < len(ghosts):
                name, state = ghosts[k]
                slot.show(name)
                slot.pose(state, self.pace)
            else:
                slot.show(None)
