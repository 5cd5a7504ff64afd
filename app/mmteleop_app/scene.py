"""What every robot's 3D scene is built with: the closed-form URDF poser, matte
materials, lights and ground, the section colours and their tint (the scene itself:
:class:`~mmteleop_app.robot_scene.DescribedRobotScene`, live page and replay)."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import viser
import yourdfpy
from viser.extras import ViserUrdf

from mmteleop.quaternion import quat_multiply_floats

from ._viser_private import joint_frames, urdf_scale

logger = logging.getLogger(__name__)

PLATFORM_RGB = (31, 119, 180)
"""Colour of the platform (velocities, trail, activation)."""
ARM_RGB = (255, 127, 14)
"""Colour of the arm (joint velocities, end-effector trail, activation)."""
FROZEN_RGB = (185, 185, 190)
"""Colour of a frozen section."""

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
