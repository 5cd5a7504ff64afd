"""The 3D scene of a described robot (docs/robots.md): its URDF and meshes, posed from the
states, with one activation tint per section (``k`` sections).

Every robot is drawn by it, the embedded one included (from ``assets/robots/embedded.toml``):
the live page, replay and ``export --html``. A URDF without
base joints hangs under a frame ``/robot`` that carries the base pose; locked joints are
drawn at their home values; ``package://`` meshes are resolved from the description's
package folders (for TIAGo and PR2: the example-robot-data package).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import viser
from viser.extras import ViserUrdf

from mmteleop.io.recorded_robot import RecordedRobot
from mmteleop.io.urdf_meshes import load_robot_urdf
from mmteleop.robot.description import RobotDescription
from mmteleop.runtime import HistorySnapshot
from mmteleop.state import StepState

from ._viser_private import joint_frames
from .scene import (
    ARM_RGB,
    LABEL_OFFSET,
    PLATFORM_RGB,
    Pace,
    UrdfPoser,
    _add_environment,
    _changed,
    _mix,
    matte_materials,
    no_pace,
)
from .trails import FadingTrail

__all__ = ["SECTION_GUI_COLORS", "DescribedRobotScene", "recorded_scene", "section_colors"]

_MIDDLE_RGB = ((44, 160, 44), (148, 103, 189), (23, 190, 207), (188, 189, 34))
_MIDDLE_GUI = ("green", "violet", "cyan", "lime")
SECTION_GUI_COLORS = ("blue", "orange")
"""The page's bar colours of a two-section robot (platform blue, arm orange)."""


def joint_map(urdf_names: Sequence[str], description: RobotDescription
              ) -> tuple[np.ndarray, list[tuple[int, int]], list[tuple[int, int]]]:
    """How a state poses a URDF drawn by viser: its actuated joints' home configuration,
    and ``(URDF index, state index)`` of the section joints (``state.q``) and of the
    URDF's own base joints (``state.base``); locked joints stay at home."""
    names = list(urdf_names)
    home = description.home_map
    cfg = np.array([home.get(n, 0.0) for n in names])
    joints = [(names.index(j), k) for k, j in enumerate(description.joints) if j in names]
    base = [(names.index(j), k) for k, j in enumerate(description.base_joints) if j in names]
    return cfg, joints, base


def body_extent(urdf: Any, names: Sequence[str], cfg: np.ndarray) -> tuple[float, float]:
    """The robot's body around its base at configuration ``cfg`` (``names`` order):
    ``(footprint half-width, height)`` [m] of its visual meshes' bounds (at least the
    embedded robot's, :data:`~.camera.BODY`), so that the camera frames all of it, head
    included (issue 25: TIAGo's head was cut off)."""
    from .camera import BODY

    try:
        urdf.update_cfg(dict(zip(names, (float(v) for v in cfg))))
        lo, hi = np.asarray(urdf.scene.bounds, dtype=float)
    except Exception:  # no meshes, or a URDF yourdfpy cannot pose: the default
        return BODY
    half = float(np.max(np.abs(np.concatenate([lo[:2], hi[:2]]))))
    return max(BODY[0], min(half, 2.0)), max(BODY[1], min(float(hi[2]), 3.0))


def body_lifts(urdf: Any, names: Sequence[str], cfg: np.ndarray,
               joints: Sequence[tuple[int, int]]) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """How the body's height follows each prismatic section joint (a torso lift):
    ``(index in names, q samples, body heights)`` at the joint's lower limit, home and
    upper limit, the others at ``cfg`` [m]; :func:`body_extent` each (issue 25: at the
    end of the paper scenario PR2's torso is 0.16 m up and the head left the view)."""
    lifts = []
    for i, _ in joints:
        joint = urdf.joint_map.get(names[i])
        limit = getattr(joint, "limit", None)
        if joint is None or joint.type != "prismatic" or limit is None:
            continue
        lo, hi = float(limit.lower), float(limit.upper)
        home = min(hi, max(lo, float(cfg[i])))
        qs = np.array(sorted({lo, home, hi}))
        heights = []
        for q in qs:
            probe = np.array(cfg, dtype=float)
            probe[i] = q
            heights.append(body_extent(urdf, names, probe)[1])
        lifts.append((i, qs, np.array(heights)))
    body_extent(urdf, names, cfg)  # leave the URDF posed at cfg
    return lifts


def section_colors(k: int) -> tuple[list[tuple[int, int, int]], list[str]]:
    """RGB tints and page colour names of ``k`` sections: first blue, last orange."""
    rgb = [PLATFORM_RGB, *(_MIDDLE_RGB[i % 4] for i in range(k - 2)), ARM_RGB]
    gui = [SECTION_GUI_COLORS[0], *(_MIDDLE_GUI[i % 4] for i in range(k - 2)),
           SECTION_GUI_COLORS[1]]
    return rgb, gui


class DescribedRobotScene:
    """Ground, the robot, the target, trails and per-section activation markers.

    Args:
        server: The viser server.
        description: The robot.
        trail_seconds: Age at which trails have faded out [s].
    """

    def __init__(self, server: viser.ViserServer, description: RobotDescription,
                 trail_seconds: float = 20.0) -> None:
        self.server, self.description = server, description
        self.trail_seconds = trail_seconds
        scene = server.scene
        _add_environment(scene)
        urdf = matte_materials(load_robot_urdf(description))  # missing meshes: one line
        self.base_frame = scene.add_frame("/robot", show_axes=False)
        self.urdf = ViserUrdf(server, urdf_or_path=urdf, root_node_name="/robot")
        self._cfg, self._index, self._base_index = joint_map(
            self.urdf.get_actuated_joint_names(), description)
        self.poser = UrdfPoser(self.urdf, urdf, self._cfg.copy())
        names = self.urdf.get_actuated_joint_names()
        self._home_body = body_extent(urdf, names, self._cfg)
        self._lifts = body_lifts(urdf, names, self._cfg, self._index)
        self.body = self._home_body
        """``(footprint half-width, height)`` [m] at the latest state (the height follows
        a torso lift, :func:`body_lifts`): what the camera frames."""
        self.colors, self.gui_colors = section_colors(len(description.section_sizes))
        self._add_markers(scene, joint_frames(self.urdf, urdf), urdf)
        self.target = scene.add_frame("/target", axes_length=0.16, axes_radius=0.009,
                                      origin_radius=0.022, origin_color=(220, 40, 40))
        # a world node below the target, off the gizmo's handles (+x, +y, +z)
        self.target_label = scene.add_label("/target_label", "target",
                                            position=LABEL_OFFSET, font_screen_scale=0.8)
        self.error_line = scene.add_line_segments(
            "/error_line", points=np.zeros((1, 2, 3)), colors=(220, 40, 40), thickness=0.006)
        self.platform_trail = FadingTrail(scene, "/trails/platform", PLATFORM_RGB, 0.018,
                                          window=self.trail_seconds)
        self.ee_trail = FadingTrail(scene, "/trails/ee", ARM_RGB, 0.012,
                                    window=self.trail_seconds)
        self._shown: dict[str, np.ndarray] = {}
        self._last_tint: tuple[tuple[int, int, int], ...] | None = None
        self.pace: Pace = no_pace

    def _add_markers(self, scene: viser.SceneApi, frames: dict[str, Any] | None,
                     urdf: Any) -> None:
        """A ring around the base (if it moves) and a sphere at every section joint.

        The ring rides on the base: on ``/robot``, or, for a URDF with base joints of
        its own (the embedded robot's), on its yaw joint's frame, lowered to the ground.
        """
        self.markers: list[tuple[int, Any]] = []
        desc = self.description
        first = 0
        if desc.base_kind != "fixed":
            parent, z = "/robot", 0.008
            yaw = desc.base_joints[-1] if self._base_index else None
            if yaw is not None and frames is not None and yaw in frames:
                child = urdf.joint_map[yaw].child  # its frame at the URDF's zero pose
                parent = frames[yaw].name
                z = 0.008 - float(urdf.get_transform(child)[2, 3])
            ring = trimesh.creation.annulus(r_min=0.45, r_max=0.52, height=0.012, sections=64)
            halo = scene.add_mesh_simple(f"{parent}/activation", vertices=ring.vertices,
                                         faces=ring.faces, color=PLATFORM_RGB, opacity=0.85,
                                         position=(0.0, 0.0, z))
            self.platform_halo = halo
            self.markers.append((0, halo))
            first = 1
        if frames is None:
            return
        for i, section in enumerate(desc.sections, start=first):
            for joint in section.joints:
                if joint in frames:
                    handle = scene.add_icosphere(
                        f"{frames[joint].name}/activation", radius=0.05, subdivisions=2,
                        color=self.colors[i], opacity=0.55, cast_shadow=False)
                    self.markers.append((i, handle))

    def update(self, state: StepState, activation: Sequence[float],
               target: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Pose the robot, the target and the tint (inside ``server.atomic()``)."""
        cfg = self._cfg
        for i, k in self._index:
            cfg[i] = state.q[k]
        for i, k in self._base_index:
            cfg[i] = state.base[k]
        self.poser.update(cfg, self.pace)
        if self._lifts:
            half, height = self._home_body
            for i, qs, heights in self._lifts:
                height += float(np.interp(cfg[i], qs, heights)) - self._home_body[1]
            self.body = (half, height)
        if not self._base_index and self.description.base_kind != "fixed":
            base = np.asarray(state.base, dtype=float)
            if _changed(self._shown.get("base"), base):
                self._shown["base"] = base.copy()
                self.base_frame.position = (float(base[0]), float(base[1]), 0.0)
                half = 0.5 * float(base[2])
                self.base_frame.wxyz = (math.cos(half), 0.0, 0.0, math.sin(half))
        p_t, q_t = target if target is not None else (state.p_world_target, state.q_world_target)
        pose = np.concatenate([np.asarray(p_t, dtype=float), np.asarray(q_t, dtype=float)])
        if _changed(self._shown.get("target"), pose):
            self._shown["target"] = pose
            self.target.position, self.target.wxyz = pose[:3], pose[3:]
            self.target_label.position = pose[:3] + LABEL_OFFSET
        line = np.concatenate([np.asarray(state.p_world_ee, dtype=float), pose[:3]])
        if _changed(self._shown.get("line"), line):
            self._shown["line"] = line
            self.error_line.points = line.reshape(1, 2, 3).astype(np.float32)
        self._tint(activation)

    def _tint(self, activation: Sequence[float]) -> None:
        tint = tuple(_mix(rgb, a) for rgb, a in zip(self.colors, activation))
        if tint != self._last_tint:
            self._last_tint = tint
            for i, handle in self.markers:
                handle.color = tint[i]

    def update_trails(self, snap: HistorySnapshot) -> None:
        """Redraw the base and operating-frame paths, fading by age."""
        if len(snap) < 2:
            self.platform_trail.hide()
            self.ee_trail.hide()
            return
        base = np.column_stack([snap.base[:, :2], np.full(len(snap), 0.01)])
        self.platform_trail.update(base, snap.t)
        self.ee_trail.update(snap.p_world_ee, snap.t)


def recorded_scene(server: viser.ViserServer, robot: RecordedRobot, joint_names: Sequence[str],
                   *, trail_seconds: float, urdf_path: Path | None = None
                   ) -> DescribedRobotScene:
    """The scene of a recording's robot (replay, ``export --html``): the live page's, from
    the description the recording carries (the embedded robot's: its own, with
    ``urdf_path`` as its URDF if given).

    Args:
        server: The viser server.
        robot: The recording's robot (:func:`mmteleop.io.recorded_robot.recorded_robot`).
        joint_names: The recorded configuration names (kept for the callers; the
            description names the joints).
        trail_seconds: Age at which trails have faded out [s].
        urdf_path: The embedded robot's URDF (a regenerated one, ``mmteleop urdf``).
    """
    from mmteleop.robot.shipped import embedded_description

    desc = robot.description or embedded_description(urdf_path)
    return DescribedRobotScene(server, desc, trail_seconds=trail_seconds)
