"""The 3D scene shared by the live and the replay page: the robot posed from its URDF,
the target, fading trails and the activation tint of the platform and the arm."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import trimesh
import viser
import yourdfpy
from viser.extras import ViserUrdf

from mmteleop.quaternion import quat_multiply_floats
from mmteleop.runtime import HistorySnapshot
from mmteleop.state import StepState

from ._viser_private import joint_frames, urdf_scale
from .trails import FadingTrail

logger = logging.getLogger(__name__)

PLATFORM_RGB = (31, 119, 180)
"""Colour of the platform (velocities, trail, activation)."""
ARM_RGB = (255, 127, 14)
"""Colour of the arm (joint velocities, end-effector trail, activation)."""
FROZEN_RGB = (185, 185, 190)
"""Colour of a frozen section."""

PIN_BASE_YAW = 3
"""Pinocchio joint index of the platform's yaw joint (after x and y)."""
PIN_ARM_MARKERS = tuple(range(5, 12))
"""Pinocchio joint indices of arm joints 2..8, which carry an activation marker."""

POSE_TOLERANCE = 1e-6
"""Joint and Cartesian changes [rad, m] below which the scene is not updated (far below
what a browser can show; viser itself ignores changes of a few 1e-6)."""

LABEL_OFFSET = np.array([0.0, 0.0, -0.09])
"""Where the "target" label sits relative to the target [m], world frame."""

Pace = Callable[[], object]
"""Called between the pieces of a display update (see :meth:`ControlLoop.yield_to_step`):
it may sleep so that the control thread's next step does not find the GIL taken."""


def no_pace() -> None:
    """The :data:`Pace` of a page without a control loop: never waits."""
    return None


def _mix(rgb: Sequence[int], activation: float) -> tuple[int, int, int]:
    a = min(1.0, max(0.0, float(activation)))
    out = np.asarray(FROZEN_RGB, float) * (1.0 - a) + np.asarray(rgb, float) * a
    return (int(out[0]), int(out[1]), int(out[2]))


def _changed(shown: np.ndarray | None, value: np.ndarray) -> bool:
    """True if ``value`` differs from what is shown by more than :data:`POSE_TOLERANCE`."""
    return shown is None or shown.shape != value.shape or not bool(
        np.max(np.abs(value - shown)) <= POSE_TOLERANCE)


def load_urdf(urdf_path: Path) -> yourdfpy.URDF:
    """The robot's URDF for :class:`ViserUrdf`, with matte (non-metallic) materials.

    The URDF's primitive visuals carry plain colours; exported to glTF without a
    material they render fully metallic, i.e. black without an environment map.
    """
    urdf_path = Path(urdf_path)
    urdf = yourdfpy.URDF.load(
        urdf_path, build_scene_graph=True, load_meshes=True,
        filename_handler=partial(yourdfpy.filename_handler_magic, dir=urdf_path.parent),
    )
    return matte_materials(urdf)


def matte_materials(urdf: yourdfpy.URDF) -> yourdfpy.URDF:
    """``urdf`` with each plainly coloured visual given a matte (non-metallic) material.

    Exported to glTF without a material, a plain colour renders fully metallic, i.e.
    black without an environment map (the page has none).
    """
    if urdf.scene is not None:
        for mesh in urdf.scene.geometry.values():
            if isinstance(mesh, trimesh.Trimesh) and isinstance(
                mesh.visual, trimesh.visual.ColorVisuals
            ):
                rgba = np.asarray(mesh.visual.main_color, dtype=np.uint8)
                mesh.visual = trimesh.visual.TextureVisuals(
                    material=trimesh.visual.material.PBRMaterial(
                        baseColorFactor=rgba, metallicFactor=0.05, roughnessFactor=0.6,
                    )
                )
    return urdf


class UrdfPoser:
    """Poses the robot of a :class:`ViserUrdf` from its joint values, cheaply.

    ``ViserUrdf.update_cfg`` recomputes every link transform of the URDF through
    yourdfpy and trimesh and assigns all of them (the display thread's largest cost,
    and GIL time taken from the control thread). Here each moving joint's transform is
    its fixed origin times the joint motion in closed form (a quaternion product for a
    revolute joint, a translation for a prismatic one), assigned only when that joint
    moved by more than :data:`POSE_TOLERANCE`; fixed joints are posed once. When the
    URDF has joints this does not handle (mimic, planar, floating) or viser's handles
    are not where it expects them, it falls back to ``update_cfg``; it checks itself
    against ``update_cfg`` once at construction.

    Args:
        viser_urdf: The robot in the scene.
        urdf: The URDF it was built from.
        cfg0: A configuration to pose it in now (actuated joint order).
    """

    def __init__(self, viser_urdf: ViserUrdf, urdf: yourdfpy.URDF, cfg0: np.ndarray) -> None:
        self._viser_urdf = viser_urdf
        viser_urdf.update_cfg(cfg0)  # every frame, fixed ones included, once
        self._joints: list[tuple[Any, bool, tuple[float, ...], tuple[float, ...],
                                 np.ndarray, np.ndarray]] = []
        self._last = np.array(cfg0, dtype=float)
        self.fast = self._build(viser_urdf, urdf) and self._self_check(cfg0)
        if not self.fast:
            logger.debug("URDF poser: falling back to ViserUrdf.update_cfg")

    def _build(self, viser_urdf: ViserUrdf, urdf: yourdfpy.URDF) -> bool:
        """Collect each actuated joint's frame, type, origin and axis; False if this
        URDF or viser's handles are not what the closed form handles."""
        frames = joint_frames(viser_urdf, urdf)
        names = list(urdf.actuated_joint_names)
        if frames is None or urdf_scale(viser_urdf) != 1.0:
            return False
        by_name = {}
        for name, frame in frames.items():
            joint = urdf.joint_map[name]
            if joint.mimic is not None or joint.type not in ("fixed", "revolute",
                                                             "continuous", "prismatic"):
                return False
            if joint.type != "fixed":
                by_name[joint.name] = (joint, frame)
        if sorted(by_name) != sorted(names):
            return False
        for name in names:
            joint, frame = by_name[name]
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, float)
            rot = origin[:3, :3]
            axis = np.asarray(joint.axis, float)
            q_origin = tuple(float(x) for x in viser.transforms.SO3.from_matrix(rot).wxyz)
            self._joints.append((frame, joint.type == "prismatic", q_origin,
                                 tuple(float(x) for x in axis), origin[:3, 3].copy(), rot))
        return True

    def _self_check(self, cfg0: np.ndarray) -> bool:
        """True if the closed form matches ``update_cfg`` at a configuration away from
        ``cfg0`` (1e-9 in position and quaternion, up to its sign)."""
        probe = np.asarray(cfg0, float) + np.linspace(0.1, 0.6, len(self._joints))
        self._viser_urdf.update_cfg(probe)
        expected = [(np.array(f.wxyz), np.array(f.position)) for f, *_ in self._joints]
        self._viser_urdf.update_cfg(cfg0)
        for k, (frame, *_) in enumerate(self._joints):
            wxyz, pos = self._pose(k, float(probe[k]))
            w = np.asarray(frame.wxyz if wxyz is None else wxyz, dtype=float)
            t = np.asarray(frame.position if pos is None else pos, dtype=float)
            ew, et = expected[k]
            if not (np.allclose(t, et, rtol=0.0, atol=1e-9)
                    and min(np.abs(w - ew).max(), np.abs(w + ew).max()) < 1e-9):
                return False
        return True

    def _pose(self, k: int, q: float) -> tuple[tuple[float, float, float, float] | None,
                                             tuple[float, float, float] | None]:
        """The (wxyz, position) of joint ``k``'s frame at ``q``; None: constant."""
        _, prismatic, q_origin, axis, t_origin, rot = self._joints[k]
        if prismatic:
            d = rot @ np.array(axis) * q
            return None, (float(t_origin[0] + d[0]), float(t_origin[1] + d[1]),
                          float(t_origin[2] + d[2]))
        s, c = math.sin(0.5 * q), math.cos(0.5 * q)
        return quat_multiply_floats(q_origin, (c, s * axis[0], s * axis[1], s * axis[2])), None

    def update(self, cfg: np.ndarray, pace: Pace = no_pace) -> bool:
        """Pose the robot at ``cfg`` (actuated joint order); False if nothing moved.
        ``pace`` is called before each joint that is sent."""
        if not self.fast:
            moved = bool(np.max(np.abs(cfg - self._last)) > POSE_TOLERANCE)
            if moved:
                self._viser_urdf.update_cfg(cfg)
                self._last = np.array(cfg, dtype=float)
            return moved
        moved = False
        last = self._last
        for k, q in enumerate(cfg.tolist()):
            if abs(q - last[k]) <= POSE_TOLERANCE:
                continue
            last[k] = q
            moved = True
            pace()
            wxyz, pos = self._pose(k, q)
            frame = self._joints[k][0]
            if wxyz is not None:
                frame.wxyz = wxyz
            if pos is not None:
                frame.position = pos
        return moved


def _add_environment(scene: viser.SceneApi) -> None:
    """Lights, ground grid and world axes."""
    # No HDRI environment map: with software WebGL (VMs, remote desktops, CI) it
    # drops the frame rate below 1 fps; the default lights look fine for primitives.
    scene.configure_environment_map(None)
    scene.configure_default_lights(enabled=True, cast_shadow=True)
    scene.add_light_hemisphere(
        "/lights/hemisphere", sky_color=(255, 255, 255), ground_color=(150, 150, 160),
        intensity=2.2,
    )
    scene.add_light_ambient("/lights/ambient", intensity=0.6)
    scene.add_grid(
        "/ground", width=12.0, height=12.0, cell_size=0.25, section_size=1.0,
        plane="xy", position=(0.0, 0.0, -0.001), infinite_grid=True, fade_distance=30.0,
    )
    scene.add_frame("/world_axes", axes_length=0.25, axes_radius=0.008)


_Node = tuple[str, tuple[float, float, float]]
"""A scene node's name and position [m]."""


def _marker_nodes(
    frames: dict[str, Any] | None, model: pin.Model, data: pin.Data
) -> tuple[bool, _Node, list[_Node]]:
    """Where the activation markers go: (attached, (ring name, ring position), [(joint
    sphere name, position)]).

    Where the URDF's joint frames are known the markers are children of those frames,
    at the joint origins, and move with the robot without a message of their own;
    else they are world nodes that :meth:`RobotScene.update` places every frame.
    """
    pin_names = list(model.names)
    attached = frames is not None and all(
        pin_names[j] in frames for j in (PIN_BASE_YAW, *PIN_ARM_MARKERS))
    if not attached:
        return False, ("/activation/platform", (0.0, 0.0, 0.008)), [
            (f"/activation/arm/joint_{k}", (0.0, 0.0, 0.0)) for k in range(2, 9)]
    assert frames is not None
    pin.forwardKinematics(model, data, pin.neutral(model))
    z_base = float(data.oMi[PIN_BASE_YAW].translation[2])
    ring = (f"{frames[pin_names[PIN_BASE_YAW]].name}/activation", (0.0, 0.0, 0.008 - z_base))
    return True, ring, [(f"{frames[pin_names[j]].name}/activation", (0.0, 0.0, 0.0))
                        for j in PIN_ARM_MARKERS]


class RobotScene:
    """The 3D scene: ground grid, robot (URDF), target frame, fading trails and the
    activation tint of the platform and the arm.

    Args:
        server: The viser server (scene shared by all clients).
        urdf_path: URDF of the robot.
        joint_names: Names of the 11 configuration entries ``[x, y, phi, q1..q8]``.
        trail_seconds: Age at which trails have faded out [s].
        kinematics: Pinocchio model of the same robot for the activation markers (the
            live page passes its simulation's ``MobileManipulator.model``); the scene
            only reads it, with a ``Data`` of its own, so it never touches the control
            thread's. None: built from ``urdf_path`` (the replay page has no other).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        urdf_path: Path,
        joint_names: Sequence[str],
        trail_seconds: float = 20.0,
        *,
        kinematics: pin.Model | None = None,
    ) -> None:
        self.server = server
        self.trail_seconds = trail_seconds
        scene = server.scene
        _add_environment(scene)
        urdf = load_urdf(urdf_path)
        self.urdf = ViserUrdf(server, urdf_or_path=urdf, root_node_name="/robot")
        names = list(joint_names)
        self._cfg_index = np.array([names.index(n) for n in self.urdf.get_actuated_joint_names()])
        self.poser = UrdfPoser(self.urdf, urdf, np.zeros(len(self._cfg_index)))
        self._pin_model = (kinematics if kinematics is not None
                           else pin.buildModelFromUrdf(str(urdf_path)))
        self._pin_data = self._pin_model.createData()
        self._pin_index = np.array([names.index(n) for n in self._pin_model.names[1:]])
        self.target = scene.add_frame(
            "/target", axes_length=0.16, axes_radius=0.009, origin_radius=0.022,
            origin_color=(220, 40, 40),
        )
        # A world node below the target, off the gizmo's handles (its world-aligned
        # arrows and planes point to +x, +y, +z).
        self.target_label = scene.add_label("/target_label", "target",
                                            position=LABEL_OFFSET, font_screen_scale=0.8)
        self.error_line = scene.add_line_segments(
            "/error_line", points=np.zeros((1, 2, 3)), colors=(220, 40, 40), thickness=0.006,
        )
        self.platform_trail = FadingTrail(scene, "/trails/platform", PLATFORM_RGB, 0.018,
                                          window=trail_seconds)
        self.ee_trail = FadingTrail(scene, "/trails/ee", ARM_RGB, 0.012, window=trail_seconds)
        self._add_markers(scene, joint_frames(self.urdf, urdf))
        self._last_tint: tuple[tuple[int, int, int], tuple[int, int, int]] | None = None
        self._frames_since_tint = 0
        self._shown_target: np.ndarray | None = None  # (7,) p and wxyz
        self._shown_line: np.ndarray | None = None  # (6,) ee and target positions
        self.pace: Pace = no_pace
        """Called between the pieces of an update (the live app yields to the loop)."""

    def _add_markers(self, scene: viser.SceneApi, frames: dict[str, Any] | None) -> None:
        """The activation markers: a ring around the platform and one plain sphere per
        arm joint 2..8 (joint 1's origin is on the ground, under the column).

        Separate nodes, not one batched mesh: a batched mesh's instance positions were
        seen to stop following the robot in a browser that connected late.
        """
        self.markers_attached, (halo_name, halo_pos), joint_nodes = _marker_nodes(
            frames, self._pin_model, self._pin_data)
        ring = trimesh.creation.annulus(r_min=0.50, r_max=0.58, height=0.012, sections=64)
        self.platform_halo = scene.add_mesh_simple(
            halo_name, vertices=ring.vertices, faces=ring.faces,
            color=PLATFORM_RGB, opacity=0.85, position=halo_pos,
        )
        self.arm_joints = [
            scene.add_icosphere(
                name, radius=0.06, color=ARM_RGB, subdivisions=2, opacity=0.55,
                cast_shadow=False, position=position,
            )
            for name, position in joint_nodes
        ]

    def update(
        self,
        state: StepState,
        activation: tuple[float, float],
        target: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Pose the robot, the target and the tint (call inside ``server.atomic()``).

        Only what moved by more than :data:`POSE_TOLERANCE` is sent: an idle robot
        costs next to nothing, to the display thread and to every viewer.
        """
        cfg = np.concatenate([state.base, state.q])
        moved = self.poser.update(cfg[self._cfg_index], self.pace)
        p_t, q_t = target if target is not None else (state.p_world_target, state.q_world_target)
        pose = np.concatenate([np.asarray(p_t, dtype=float), np.asarray(q_t, dtype=float)])
        if _changed(self._shown_target, pose):
            self._shown_target = pose
            self.target.position = pose[:3]
            self.target.wxyz = pose[3:]
            self.target_label.position = pose[:3] + LABEL_OFFSET
        line = np.concatenate([np.asarray(state.p_world_ee, dtype=float), pose[:3]])
        if _changed(self._shown_line, line):
            self._shown_line = line
            self.error_line.points = line.reshape(1, 2, 3).astype(np.float32)
        if moved and not self.markers_attached:
            self._place_markers(cfg)
        self._tint(activation)

    def _place_markers(self, cfg: np.ndarray) -> None:
        """Put the world-node markers where Pinocchio puts the platform and joints 2..8
        at ``cfg`` (11,) (only when they are not attached to the URDF's frames)."""
        pin.forwardKinematics(self._pin_model, self._pin_data, cfg[self._pin_index])
        for handle, j in zip(self.arm_joints, PIN_ARM_MARKERS, strict=True):
            self.pace()
            handle.position = np.array(self._pin_data.oMi[j].translation, dtype=float)
        self.platform_halo.position = (float(cfg[0]), float(cfg[1]), 0.008)

    def _tint(self, activation: tuple[float, float]) -> None:
        """Colour the markers by the sections' activation (platform, arm) in [0, 1]."""
        tint = (_mix(PLATFORM_RGB, activation[0]), _mix(ARM_RGB, activation[1]))
        self._frames_since_tint += 1
        # On change, and once a second anyway (a browser that joined late gets it too).
        if tint != self._last_tint or self._frames_since_tint >= 30:
            self._frames_since_tint = 0
            self._last_tint = tint
            self.platform_halo.color = tint[0]
            for handle in self.arm_joints:
                handle.color = tint[1]

    def update_trails(self, snap: HistorySnapshot) -> None:
        """Redraw the platform and end-effector paths, fading by age (only the chunks
        that changed are sent: :class:`~mmteleop_app.trails.FadingTrail`)."""
        if len(snap) < 2:
            self.platform_trail.hide()
            self.ee_trail.hide()
            return
        base = np.column_stack([snap.base[:, :2], np.full(len(snap), 0.01)])
        self.pace()
        self.platform_trail.update(base, snap.t)
        self.pace()
        self.ee_trail.update(snap.p_world_ee, snap.t)
