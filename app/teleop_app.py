"""Live teleoperation in the browser: ``mmteleop serve``.

A thin layer wiring library objects to viser: the :class:`~mmteleop.runtime.loop.ControlLoop`
runs the controller on its own thread; this module draws its latest state at a steady
display rate and turns browser events into validated loop inputs. One browser at a
time is the operator (:class:`~mmteleop.runtime.loop.OperatorSeat`); everyone else watches
with disabled inputs that the server ignores anyway.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import re
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import trimesh
import viser
import viser.uplot
import yourdfpy
from viser.extras import ViserUrdf

from app.signals import serve_until_stopped
from mmteleop.quaternion import quat_multiply_floats
from mmteleop.runtime import (
    EPS_SOURCES,
    ControlLoop,
    HistorySnapshot,
    LoopStats,
    OperatorAccess,
    OperatorSeat,
    ReachCheck,
    RecordingStatus,
    Verdict,
    generate_token,
    is_loopback_host,
    reach_check,
)
from mmteleop.state import StepState
from mmteleop.weighting import section_activation

logger = logging.getLogger(__name__)

PLATFORM_RGB = (31, 119, 180)
"""Colour of the platform (velocities, trail, activation)."""
ARM_RGB = (255, 127, 14)
"""Colour of the arm (joint velocities, end-effector trail, activation)."""
FROZEN_RGB = (185, 185, 190)
"""Colour of a frozen section."""
_BACKGROUND_RGB = np.array([240.0, 240.0, 240.0])
_AXIS_RGB = ("#d62728", "#2ca02c", "#1f77b4")
_JOINT_RGB = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf",
)
_FILE_NAME_RE = re.compile(r"[^A-Za-z0-9._-]+")
MAX_FILE_NAME = 120
"""Longest recording file name accepted from the page [characters]."""


# --------------------------------------------------------------------------------------
# Shared scene and plots (also used by the replay app)
# --------------------------------------------------------------------------------------


def _mix(rgb: Sequence[int], activation: float) -> tuple[int, int, int]:
    a = min(1.0, max(0.0, float(activation)))
    out = np.asarray(FROZEN_RGB, float) * (1.0 - a) + np.asarray(rgb, float) * a
    return (int(out[0]), int(out[1]), int(out[2]))


def _fading_segments(
    points: np.ndarray, t: np.ndarray, rgb: Sequence[int], window: float
) -> tuple[np.ndarray, np.ndarray]:
    """Line segments through ``points`` coloured from ``rgb`` (new) to background (old)."""
    seg = np.stack([points[:-1], points[1:]], axis=1)
    age = np.clip((t[-1] - t) / max(window, 1e-6), 0.0, 1.0) * 0.9
    cols = np.asarray(rgb, float)[None, :] * (1.0 - age[:, None]) + _BACKGROUND_RGB * age[:, None]
    cols = np.stack([cols[:-1], cols[1:]], axis=1)
    return seg.astype(np.float32), np.clip(cols, 0, 255).astype(np.uint8)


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


PIN_BASE_YAW = 3
"""Pinocchio joint index of the platform's yaw joint (after x and y)."""
PIN_ARM_MARKERS = tuple(range(5, 12))
"""Pinocchio joint indices of arm joints 2..8, which carry an activation marker."""


def _joint_frames(viser_urdf: ViserUrdf, urdf: yourdfpy.URDF) -> dict[str, Any] | None:
    """Each URDF joint's frame in the scene (its child link, at the joint origin), by
    joint name, or None where viser's ``ViserUrdf`` does not expose them as expected."""
    frames = getattr(viser_urdf, "_joint_frames", None)
    if frames is None or len(frames) != len(urdf.joint_map):
        return None
    return dict(zip(urdf.joint_map, frames, strict=True))


POSE_TOLERANCE = 1e-6
"""Joint and Cartesian changes [rad, m] below which the scene is not updated (far below
what a browser can show; viser itself ignores changes of a few 1e-6)."""


Pace = Callable[[], object]
"""Called between the pieces of a display update (see :meth:`ControlLoop.yield_to_step`):
it may sleep so that the control thread's next step does not find the GIL taken."""


def _no_pace() -> None:
    return None


class UrdfPoser:
    """Poses the robot of a :class:`ViserUrdf` from its joint values, cheaply.

    ``ViserUrdf.update_cfg`` recomputes every link transform of the URDF through
    yourdfpy and trimesh and assigns all of them (about 3 ms per frame for this robot,
    the display thread's largest cost, and GIL time taken from the control thread).
    Here each moving joint's transform is its fixed origin times the joint motion in
    closed form (a quaternion product for a revolute joint, a translation for a
    prismatic one), assigned only when that joint moved by more than
    :data:`POSE_TOLERANCE`; fixed joints are posed once. When the URDF has joints this
    does not handle (mimic, planar, floating) or viser's handles are not where it
    expects them, it falls back to ``update_cfg``; it checks itself against
    ``update_cfg`` once at construction.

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
        self.fast = self._build(viser_urdf, urdf, cfg0)
        if not self.fast:
            logger.debug("URDF poser: falling back to ViserUrdf.update_cfg")

    def _build(self, viser_urdf: ViserUrdf, urdf: yourdfpy.URDF, cfg0: np.ndarray) -> bool:
        frames = _joint_frames(viser_urdf, urdf)
        names = list(urdf.actuated_joint_names)
        scale = float(getattr(viser_urdf, "_scale", 1.0))
        if frames is None or scale != 1.0:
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
        # Self-check against update_cfg at a configuration away from cfg0.
        probe = np.asarray(cfg0, float) + np.linspace(0.1, 0.6, len(names))
        viser_urdf.update_cfg(probe)
        expected = [(np.array(f.wxyz), np.array(f.position)) for f, *_ in self._joints]
        viser_urdf.update_cfg(cfg0)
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

    def update(self, cfg: np.ndarray, pace: Pace = _no_pace) -> bool:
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


class RobotScene:
    """The 3D scene: ground grid, robot (URDF), target frame, fading trails and the
    activation tint of the platform and the arm.

    Args:
        server: The viser server (scene shared by all clients).
        urdf_path: URDF of the robot.
        joint_names: Names of the 11 configuration entries ``[x, y, phi, q1..q8]``.
        trail_seconds: Age at which trails have faded out [s].
    """

    def __init__(
        self,
        server: viser.ViserServer,
        urdf_path: Path,
        joint_names: Sequence[str],
        trail_seconds: float = 20.0,
    ) -> None:
        self.server = server
        self.trail_seconds = trail_seconds
        scene = server.scene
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
        urdf = load_urdf(urdf_path)
        self.urdf = ViserUrdf(server, urdf_or_path=urdf, root_node_name="/robot")
        names = list(joint_names)
        self._cfg_index = np.array([names.index(n) for n in self.urdf.get_actuated_joint_names()])
        self.poser = UrdfPoser(self.urdf, urdf, np.zeros(len(self._cfg_index)))
        # Independent kinematics for the display thread (never touches the loop's model).
        self._pin_model = pin.buildModelFromUrdf(str(urdf_path))
        self._pin_data = self._pin_model.createData()
        self._pin_index = np.array([names.index(n) for n in self._pin_model.names[1:]])

        self.target = scene.add_frame(
            "/target", axes_length=0.16, axes_radius=0.009, origin_radius=0.022,
            origin_color=(220, 40, 40),
        )
        scene.add_label("/target/label", "target", position=(0.0, 0.0, 0.07),
                        font_screen_scale=0.8)
        self.error_line = scene.add_line_segments(
            "/error_line", points=np.zeros((1, 2, 3)), colors=(220, 40, 40), thickness=0.006,
        )
        empty = np.zeros((1, 2, 3), dtype=np.float32)
        self.platform_trail = scene.add_line_segments(
            "/trails/platform", points=empty, colors=PLATFORM_RGB, thickness=0.018, visible=False,
        )
        self.ee_trail = scene.add_line_segments(
            "/trails/ee", points=empty, colors=ARM_RGB, thickness=0.012, visible=False,
        )
        # The activation markers: a ring around the platform and one plain sphere per arm
        # joint 2..8 (joint 1's origin is on the ground, under the column). Where the
        # URDF's joint frames are known they are children of those frames, at the joint
        # origins, and move with the robot without a message of their own (8 fewer per
        # frame, for every browser); else world nodes placed every frame from Pinocchio.
        # Separate nodes, not one batched mesh: a batched mesh's instance positions were
        # seen to stop following the robot in a browser that connected late.
        frames = _joint_frames(self.urdf, urdf)
        pin_names = list(self._pin_model.names)
        pin.forwardKinematics(self._pin_model, self._pin_data,
                              pin.neutral(self._pin_model))
        base_joint = pin_names[PIN_BASE_YAW]
        self.markers_attached = frames is not None and all(
            pin_names[j] in frames for j in (PIN_BASE_YAW, *PIN_ARM_MARKERS))
        ring = trimesh.creation.annulus(r_min=0.50, r_max=0.58, height=0.012, sections=64)
        if self.markers_attached:
            assert frames is not None
            z_base = float(self._pin_data.oMi[PIN_BASE_YAW].translation[2])
            halo_name = f"{frames[base_joint].name}/activation"
            halo_pos = (0.0, 0.0, 0.008 - z_base)
            joint_nodes = [(f"{frames[pin_names[j]].name}/activation", (0.0, 0.0, 0.0))
                           for j in PIN_ARM_MARKERS]
        else:
            halo_name, halo_pos = "/activation/platform", (0.0, 0.0, 0.008)
            joint_nodes = [(f"/activation/arm/joint_{k}", (0.0, 0.0, 0.0)) for k in range(2, 9)]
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
        self._last_tint: tuple[tuple[int, int, int], tuple[int, int, int]] | None = None
        self._frames_since_tint = 0
        self._shown_target: np.ndarray | None = None  # (7,) p and wxyz
        self._shown_line: np.ndarray | None = None  # (6,) ee and target positions
        self.pace: Pace = _no_pace
        """Called between the pieces of an update (the live app yields to the loop)."""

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
        pace = self.pace
        cfg = np.concatenate([state.base, state.q])
        moved = self.poser.update(cfg[self._cfg_index], pace)
        p_t, q_t = target if target is not None else (state.p_world_target, state.q_world_target)
        pose = np.concatenate([np.asarray(p_t, dtype=float), np.asarray(q_t, dtype=float)])
        if _changed(self._shown_target, pose):
            self._shown_target = pose
            self.target.position = pose[:3]
            self.target.wxyz = pose[3:]
        line = np.concatenate([np.asarray(state.p_world_ee, dtype=float), pose[:3]])
        if _changed(self._shown_line, line):
            self._shown_line = line
            self.error_line.points = line.reshape(1, 2, 3).astype(np.float32)
        if moved and not self.markers_attached:
            q_pin = cfg[self._pin_index]
            pin.forwardKinematics(self._pin_model, self._pin_data, q_pin)
            for handle, j in zip(self.arm_joints, PIN_ARM_MARKERS, strict=True):
                pace()
                handle.position = np.array(self._pin_data.oMi[j].translation, dtype=float)
            self.platform_halo.position = (float(state.base[0]), float(state.base[1]), 0.008)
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
        """Redraw the platform and end-effector paths, fading by age."""
        if len(snap) < 2:
            self.platform_trail.visible = False
            self.ee_trail.visible = False
            return
        base = np.column_stack([snap.base[:, :2], np.full(len(snap), 0.01)])
        self.pace()
        pts, cols = _fading_segments(base, snap.t, PLATFORM_RGB, self.trail_seconds)
        self.platform_trail.points, self.platform_trail.colors = pts, cols
        self.pace()
        pts, cols = _fading_segments(snap.p_ee, snap.t, ARM_RGB, self.trail_seconds)
        self.ee_trail.points, self.ee_trail.colors = pts, cols
        self.platform_trail.visible = True
        self.ee_trail.visible = True


@dataclass(frozen=True)
class _PlotSpec:
    title: str
    labels: tuple[str, ...]
    colors: tuple[str, ...]
    extract: Callable[[HistorySnapshot], tuple[np.ndarray, ...]]
    floor: float  # smallest half-range of the y axis
    fixed: tuple[float, float] | None = None


def _nice_ceil(x: float) -> float:
    """The smallest of 1, 2, 2.5, 5 times a power of ten that is >= ``x`` (0 for x <= 0,
    so that an idle plot keeps its floor range)."""
    if not math.isfinite(x):
        return 1.0
    if x <= 0.0:
        return 0.0
    e = 10.0 ** math.floor(math.log10(x))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if x <= m * e:
            return m * e
    return 10.0 * e  # pragma: no cover


PLOTS: tuple[_PlotSpec, ...] = (
    _PlotSpec(
        "Position error e_p [m]", ("e_x", "e_y", "e_z"), _AXIS_RGB,
        lambda s: (s.e_p[:, 0], s.e_p[:, 1], s.e_p[:, 2]), 0.05,
    ),
    _PlotSpec(
        "Orientation error e_v", ("e_vx", "e_vy", "e_vz"), _AXIS_RGB,
        lambda s: (s.e_o[:, 0], s.e_o[:, 1], s.e_o[:, 2]), 0.05,
    ),
    _PlotSpec(
        "Platform: v_x [m/s], ω [rad/s], slip v_y [m/s]", ("v_x", "ω", "v_y"),
        ("#1f77b4", "#9467bd", "#7f7f7f"), lambda s: (s.v_x, s.omega, s.v_y), 0.1,
    ),
    _PlotSpec(
        "Arm joint velocities [rad/s]", tuple(f"q̇{k}" for k in range(1, 9)), _JOINT_RGB,
        lambda s: tuple(s.dq[:, k] for k in range(8)), 0.1,
    ),
    _PlotSpec("Weighting ε", ("ε",), ("#444444",), lambda s: (s.eps,), 1.0, (-0.02, 1.02)),
)


class PlotPanel:
    """Live uPlot charts of the windowed history (numeric x axis: simulated time [s]).

    Args:
        gui: Where to add the charts (``server.gui``: shared by all clients).
        height: Height of each chart [px].
        window: Width of the time axis [s].
    """

    def __init__(self, gui: viser.GuiApi, height: int = 150, window: float = 20.0) -> None:
        self.window = float(window)
        self.pace: Pace = _no_pace
        """Called before each chart's update (the live app yields to the loop)."""
        self._handles: list[viser.GuiUplotHandle] = []
        empty = np.zeros(1)
        for spec in PLOTS:
            series: list[viser.uplot.Series] = [viser.uplot.Series(label="t [s]")]
            series += [
                viser.uplot.Series(label=lab, stroke=col, width=1.5)
                for lab, col in zip(spec.labels, spec.colors)
            ]
            rng = spec.fixed or (-spec.floor, spec.floor)
            handle = gui.add_uplot(
                data=(empty, *[empty for _ in spec.labels]),
                series=tuple(series),
                title=spec.title,
                scales={
                    "x": viser.uplot.Scale(time=False, auto=False, range=(0.0, self.window)),
                    "y": viser.uplot.Scale(auto=False, range=rng),
                },
                legend=viser.uplot.Legend(show=True),
                cursor=viser.uplot.Cursor(show=True),
                height=height,
                padding=(12, 12, 0, 0),
            )
            self._handles.append(handle)

    def update(self, snap: HistorySnapshot) -> None:
        """Show ``snap`` (oldest first)."""
        if len(snap) == 0:
            return
        t_end = float(snap.t[-1])
        x_range = (max(float(snap.t[0]), t_end - self.window), max(t_end, self.window))
        x_range = (min(x_range[0], x_range[1] - self.window), x_range[1])
        for spec, handle in zip(PLOTS, self._handles):
            self.pace()
            ys = spec.extract(snap)
            if spec.fixed is None:
                peak = max(float(np.max(np.abs(y))) for y in ys)
                half = max(spec.floor, _nice_ceil(1.1 * peak))
                y_range = (-half, half)
            else:
                y_range = spec.fixed
            handle.scales = {
                "x": viser.uplot.Scale(time=False, auto=False, range=x_range),
                "y": viser.uplot.Scale(auto=False, range=y_range),
            }
            handle.data = (snap.t, *[np.asarray(y, float) for y in ys])

    @property
    def handles(self) -> list[viser.GuiUplotHandle]:
        """The chart handles."""
        return list(self._handles)


def format_bytes(n: int) -> str:
    """``1234567`` -> ``'1.2 MB'``."""
    size = float(n)
    for unit in ("B", "kB", "MB", "GB"):
        if size < 1000.0 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1000.0
    return f"{n} B"  # pragma: no cover


def sanitize_file_name(name: str, default: str) -> str:
    """A plain ``*.mcap`` file name from browser text: no directories, safe characters."""
    base = Path(str(name).strip().replace("\\", "/")).name
    base = _FILE_NAME_RE.sub("_", base).strip("._")
    if base.endswith(".mcap"):
        base = base[: -len(".mcap")]
    base = base[: MAX_FILE_NAME - len(".mcap")].strip("._")
    if not base:
        base = default
    if not base.endswith(".mcap"):
        base += ".mcap"
    return base


def _vec3(p: Any) -> tuple[float, float, float]:
    a = np.asarray(p, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def _same_vector(applied: np.ndarray, sent: Any) -> bool:
    """True if ``sent`` (anything a browser sent) equals ``applied`` numerically."""
    try:
        arr = np.asarray(sent, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return False
    return arr.shape == applied.shape and bool(np.allclose(arr, applied, atol=1e-12))


def _default_file_name() -> str:
    return time.strftime("session-%Y%m%d-%H%M%S.mcap")


_ICONS = (
    viser.Icon.HAND_STOP, viser.Icon.HAND_OFF, viser.Icon.TARGET, viser.Icon.PLAYER_PAUSE,
    viser.Icon.PLAYER_PLAY, viser.Icon.REFRESH, viser.Icon.MOVIE, viser.Icon.PLAYER_RECORD,
    viser.Icon.PLAYER_STOP, viser.Icon.DOWNLOAD, viser.Icon.CHART_LINE,
)
"""The icons of the page."""


def _freeze_heap() -> None:
    """Exempt everything built so far (viser, meshes, models: ~200k objects) from
    Python's cyclic garbage collector.

    A full collection walks every tracked object with the GIL held: 40-60 ms here,
    every few seconds while browsers are connected, during which the control thread
    cannot run (50 deadlines dropped at 1 kHz each time). Frozen objects are still freed
    by reference counting; only cycles among them would stay (the app keeps them
    anyway).
    """
    gc.collect()
    gc.freeze()


def _warm_icons() -> None:
    """Read the page's icons once, before the control loop starts.

    viser reads an icon by opening its 1.9 MB icon archive (about 20 ms of Python per
    icon, cached per name). Left to the first browser, that is ~0.25 s of GIL-holding
    work while the loop runs, repeated by every browser that connects at the same time
    (the cache does not lock).
    """
    try:
        from viser._icons import svg_from_icon

        for icon in _ICONS:
            svg_from_icon(icon)
    except Exception:  # pragma: no cover - a viser without this helper: no harm
        logger.debug("icon warm-up skipped", exc_info=True)


# --------------------------------------------------------------------------------------
# Per-client controls
# --------------------------------------------------------------------------------------


class _ClientView:
    """The controls of one browser tab; inputs act only if this client is the operator."""

    def __init__(self, app: TeleopApp, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.id = client.client_id
        loop = app.loop
        cmd = loop.command
        lim = loop.limits
        g = client.gui
        self._shown_p = np.array(cmd.p_world_target, float)
        self._shown_q = np.array(cmd.q_world_target, float)
        self._shown_eps = float(cmd.eps)
        self._shown_v_y = float(cmd.v_y)
        self._shown_gains = (float(loop.gains.kp), float(loop.gains.ko))
        self._shown_text: dict[str, str] = {}
        self._role: tuple[Any, ...] | None = None
        self._dragging = False

        self.gizmo = client.scene.add_transform_controls(
            "/target_gizmo", scale=0.35, line_width=3.0, depth_test=False,
            position=tuple(self._shown_p), wxyz=tuple(self._shown_q), visible=False,
        )

        with g.add_folder("Operator", order=1):
            self.role_md = g.add_markdown("…")
            # Per-client widget: other viewers never receive what is typed here.
            self.token_in = g.add_text(
                "Operator token", initial_value="", visible=app.access.required,
                hint="The token printed by `mmteleop serve` at start. Needed to take "
                "control when the server is reachable from the network.",
            )
            # Password-style: mask the typed characters (Chromium, Safari; elsewhere the
            # field is still cleared after every try).
            g.add_html(
                "<style>.mantine-Flex-root:has(label[for='"
                + self.token_in._impl.uuid
                + "']) input{-webkit-text-security:disc;}</style>",
                visible=app.access.required,
            )
            self.take_btn = g.add_button("Take control", icon=viser.Icon.HAND_STOP, color="green")
            self.release_btn = g.add_button("Release control", icon=viser.Icon.HAND_OFF)
        with g.add_folder("Target and ε", order=2):
            self.eps = g.add_slider(
                "ε (0 = platform, 1 = arm)", min=0.0, max=1.0, step=0.01,
                initial_value=self._shown_eps,
                marks=((0.0, "platform"), (0.5, "0.5"), (1.0, "arm")),
                hint="Weighting variable: moves the work from the platform (0) to the arm (1).",
            )
            self.eps_source = g.add_dropdown(
                "ε source", options=EPS_SOURCES, initial_value=loop.eps_source,
                hint="manual: the slider; reach: far targets to the platform, near ones to "
                "the arm; manipulability: towards the platform as the arm nears a singularity.",
            )
            self.activation_md = g.add_markdown("")
            self.platform_bar = g.add_progress_bar(100.0, color="blue")
            self.arm_bar = g.add_progress_bar(0.0, color="orange")
            self.target = g.add_vector3(
                "Target [m]", initial_value=np.round(self._shown_p, 3),
                min=lim.target_min,
                max=lim.target_max, step=0.01,
                hint="Desired end-effector position x_rd (world). Drag the gizmo for pose.",
            )
            self.snap_btn = g.add_button("Snap target to end effector", icon=viser.Icon.TARGET)
            self.reach_md = g.add_markdown("", visible=False)
        with g.add_folder("Robot", order=3):
            self.pause_btn = g.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.reset_btn = g.add_button("Reset robot", icon=viser.Icon.REFRESH)
            self.scenario_btn = g.add_button(
                "Play paper scenario", icon=viser.Icon.MOVIE, color="violet",
                hint="Section 3 of the paper: three targets, ε switched over time.",
            )
            self.scenario_md = g.add_markdown("", visible=False)
            self.kp = g.add_slider("K_p [1/s]", min=0.0, max=lim.gain_max, step=0.1,
                                   initial_value=self._shown_gains[0])
            self.ko = g.add_slider("K_o [1/s]", min=0.0, max=lim.gain_max, step=0.1,
                                   initial_value=self._shown_gains[1])
            self.v_y = g.add_slider("Slip v_y [m/s]", min=-lim.v_y_max, max=lim.v_y_max,
                                    step=0.01, initial_value=self._shown_v_y,
                                    hint="Lateral slip of the platform (a disturbance, eq. 4).")
            self.slip_noise = g.add_slider(
                "Slip noise σ", min=0.0, max=0.2, step=0.005, initial_value=loop.slip_noise,
                hint="Random walk added to the slip [m/s per √s] (0: none).",
            )
        with g.add_folder("Record", order=4):
            self.file_name = g.add_text("File name", initial_value=_default_file_name())
            self.rec_start = g.add_button("Start recording", icon=viser.Icon.PLAYER_RECORD,
                                          color="red")
            self.rec_stop = g.add_button("Stop recording", icon=viser.Icon.PLAYER_STOP)
            self.rec_md = g.add_markdown("Not recording.")
            self.download_btn = g.add_button("Download last recording", icon=viser.Icon.DOWNLOAD,
                                             disabled=True)
        with g.add_folder("Loop", order=5, expand_by_default=True):
            self.stats_md = g.add_markdown("")

        self._wire()
        self.refresh_role()

    # ------------------------------------------------------------ helpers

    def _is_operator(self, event: Any) -> bool:
        """True if the event comes from this client while it operates; else notify."""
        if event.client is None:  # our own programmatic update
            return False
        if self.app.seat.is_operator(event.client.client_id):
            return True
        self.notify("Watching only", "Press “Take control” to operate.", color="yellow")
        return False

    def notify(self, title: str, body: str, color: Any = "red") -> None:
        """Pop a short notification in this browser."""
        try:
            self.client.add_notification(title, body, auto_close_seconds=4.0, color=color)
        except Exception:  # pragma: no cover - the client left
            logger.debug("notification to client %s failed", self.id)

    def _rejected(self, what: str, exc: Exception) -> None:
        self.notify(f"Invalid {what}", f"{exc}; kept the previous value.")

    # ------------------------------------------------------------ callbacks

    def _wire_number(
        self,
        handle: viser.GuiInputHandle[float],
        what: str,
        *,
        shown: Callable[[], float],
        current: Callable[[], float],
        apply: Callable[[float], float],
        remember: Callable[[float], None] | None = None,
    ) -> None:
        """Wire a number input to a validating loop setter.

        A watcher's value is pushed back to ``shown()``; the operator's goes through
        ``apply`` (which clamps, or raises ValueError to keep ``current()``), and the
        applied value is shown back when it differs from what was typed.
        """

        @handle.on_update
        def _(event: viser.GuiEvent) -> None:
            if not self._is_operator(event):
                handle.value = shown()
                return
            try:
                applied = apply(handle.value)
            except ValueError as exc:
                self._rejected(what, exc)
                applied = current()
            if remember is not None:
                remember(applied)
            if applied != handle.value:
                handle.value = applied

    def _wire(self) -> None:
        app, loop = self.app, self.app.loop

        @self.take_btn.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.client is None:
                return
            cid = event.client.client_id
            if not app.seat.free and not app.seat.is_operator(cid):
                self.notify("Control is taken", "Someone else is operating.", color="yellow")
                return
            if app.access.required:
                typed = self.token_in.value
                self.token_in.value = ""  # never leave the token on screen
                decision = app.access.check(cid, typed)
                if decision.verdict is Verdict.THROTTLED:
                    logger.warning("client %d: token try refused, back-off %.1f s left",
                                   cid, decision.retry_after)
                    self.notify("Too many wrong tokens",
                                f"Try again in {math.ceil(decision.retry_after)} s.")
                    return
                if not decision.granted:
                    logger.warning("client %d: wrong operator token (%d in a row)",
                                   cid, decision.failures)
                    self.notify("Wrong token",
                                f"Control refused. Next try in {decision.retry_after:.0f} s.")
                    return
                logger.info("client %d: operator token accepted", cid)
            if not app.seat.take_control(cid):
                self.notify("Control is taken", "Someone else is operating.", color="yellow")
            app.refresh_roles()

        @self.release_btn.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and app.seat.release(event.client.client_id):
                loop.release_operator()
                app.refresh_roles()

        @self.eps.on_update
        def _(event: viser.GuiEvent) -> None:
            if not self._is_operator(event):
                self.eps.value = self._shown_eps
                return
            if loop.eps_source != "manual":  # the policy sets eps; the box only shows it
                self.notify("ε is automatic", f"ε source is “{loop.eps_source}”; choose "
                            "“manual” to set it.", color="yellow")
                self.eps.value = self._shown_eps
                return
            try:
                applied = loop.set_eps(self.eps.value)
            except ValueError as exc:
                self._rejected("ε", exc)
                applied = loop.command.eps
            self._shown_eps = applied
            if applied != self.eps.value:
                self.eps.value = applied

        @self.eps_source.on_update
        def _(event: viser.GuiEvent) -> None:
            if not self._is_operator(event):
                self.eps_source.value = loop.eps_source
                return
            try:
                loop.set_eps_source(self.eps_source.value)
            except ValueError as exc:
                self._rejected("ε source", exc)
                self.eps_source.value = loop.eps_source
            self._role = None  # re-evaluate which inputs are enabled
            self.refresh_role()

        @self.target.on_update
        def _(event: viser.GuiEvent) -> None:
            if not self._is_operator(event):
                self.target.value = tuple(self._shown_p)
                return
            typed = self.target.value
            try:
                p, q = loop.set_target(typed)
            except ValueError as exc:
                self._rejected("target", exc)
                p, q = loop.command.p_world_target, loop.command.q_world_target
            # Push back only what differs from what was typed (clamped or rejected):
            # echoing the typed value would race the user's edit of the next field.
            self._shown_p, self._shown_q = p.copy(), q.copy()
            self._force_gizmo_pose(p, q)
            if not _same_vector(p, typed):
                self.target.value = _vec3(p)

        # Async (awaited in order on the event loop) so the phases arrive in order; only
        # poses during a drag count: the client may echo poses the server pushed.
        @self.gizmo.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            if event.client is None:
                return
            if event.phase == "start":  # carries no new pose: nothing to apply yet
                self._dragging = True
                return
            if not self._dragging:
                return
            if event.phase == "end":
                self._dragging = False
            if not app.seat.is_operator(event.client.client_id):
                self._force_gizmo_pose(self._shown_p, self._shown_q)
                return
            sent_p, sent_q = self.gizmo.position, self.gizmo.wxyz  # anything a client sent
            try:
                p, q = loop.set_target(sent_p, sent_q)
            except ValueError as exc:
                self._rejected("target pose", exc)
                p, q = loop.command.p_world_target, loop.command.q_world_target
            self._shown_p, self._shown_q = p.copy(), q.copy()
            self.target.value = _vec3(p)
            if not (_same_vector(p, sent_p) and _same_vector(q, sent_q)):
                # Clamped, normalised or rejected: show the pose actually applied.
                self._force_gizmo_pose(p, q)

        @self.snap_btn.on_click
        def _(event: viser.GuiEvent) -> None:
            if self._is_operator(event):
                s = loop.latest
                p, q = loop.set_target(s.p_world_ee, s.q_world_ee)
                self._show_target(p, q, force=True)

        @self.pause_btn.on_click
        def _(event: viser.GuiEvent) -> None:
            if self._is_operator(event):
                if loop.paused:
                    loop.resume()
                else:
                    loop.pause()
                app.refresh_roles()

        @self.reset_btn.on_click
        def _(event: viser.GuiEvent) -> None:
            if self._is_operator(event):
                loop.reset()

        @self.scenario_btn.on_click
        def _(event: viser.GuiEvent) -> None:
            if not self._is_operator(event):
                return
            if loop.scenario_active:
                loop.stop_scenario()
            else:
                loop.play_scenario()
            app.refresh_roles()

        def gain_cb(handle: viser.GuiInputHandle[float], which: str) -> None:
            @handle.on_update
            def _(event: viser.GuiEvent) -> None:
                if not self._is_operator(event):
                    handle.value = self._shown_gains[0 if which == "kp" else 1]
                    return
                try:
                    gains = loop.set_gains(**{which: handle.value})
                except ValueError as exc:
                    self._rejected(which, exc)
                    gains = (loop.gains.kp, loop.gains.ko)
                self._shown_gains = gains
                applied = gains[0 if which == "kp" else 1]
                if applied != handle.value:
                    handle.value = applied

        gain_cb(self.kp, "kp")
        gain_cb(self.ko, "ko")

        def remember_v_y(value: float) -> None:
            self._shown_v_y = value

        self._wire_number(self.v_y, "slip", shown=lambda: self._shown_v_y,
                          current=lambda: loop.command.v_y, apply=loop.set_v_y,
                          remember=remember_v_y)
        self._wire_number(self.slip_noise, "slip noise", shown=lambda: loop.slip_noise,
                          current=lambda: loop.slip_noise, apply=loop.set_slip_noise)

        @self.file_name.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is None:
                return
            clean = sanitize_file_name(self.file_name.value, _default_file_name())
            if clean != self.file_name.value:
                self.file_name.value = clean

        @self.rec_start.on_click
        def _(event: viser.GuiEvent) -> None:
            if not self._is_operator(event):
                return
            name = sanitize_file_name(self.file_name.value, _default_file_name())
            self.file_name.value = name
            try:
                path = loop.start_recording(app.recordings_dir / name)
            except Exception as exc:
                self.notify("Recording not started", str(exc))
                return
            self.notify("Recording", f"Writing {path}", color="green")
            app.refresh_roles()

        @self.rec_stop.on_click
        def _(event: viser.GuiEvent) -> None:
            if not self._is_operator(event):
                return
            status = loop.stop_recording()
            if status is not None:
                app.last_recording = status.path
                self.notify(
                    "Recording saved",
                    f"{status.path.name}: {status.n_written} states, "
                    f"{format_bytes(status.bytes_written)}",
                    color="green",
                )
                self.file_name.value = _default_file_name()
            app.refresh_roles()

        @self.download_btn.on_click
        def _(event: viser.GuiEvent) -> None:
            path = app.last_recording
            if event.client is None or path is None:
                return
            try:
                content = path.read_bytes()
            except OSError as exc:
                self.notify("Download failed", str(exc))
                return
            event.client.send_file_download(path.name, content, save_immediately=True)

    def _force_gizmo_pose(self, p: np.ndarray, q: np.ndarray) -> None:
        """Put the gizmo at ``(p, q)`` and push it to the browser even if viser believes
        it is there already (a client may have stored junk: wrong length, strings)."""
        impl = self.gizmo._impl
        impl.position = np.full(3, np.nan)
        impl.wxyz = np.full(4, np.nan)
        self.gizmo.position = np.asarray(p, dtype=float)
        self.gizmo.wxyz = np.asarray(q, dtype=float)

    # ------------------------------------------------------------ display-thread updates

    def _show_target(self, p: np.ndarray, q: np.ndarray, *, force: bool = False) -> None:
        if (  # a plain max rather than np.allclose: 10x cheaper, run for every browser
            not force
            and float(np.max(np.abs(np.asarray(p, dtype=float) - self._shown_p))) <= 1e-9
            and float(np.max(np.abs(np.asarray(q, dtype=float) - self._shown_q))) <= 1e-9
        ):
            return
        self._shown_p, self._shown_q = np.array(p, float), np.array(q, float)
        self.target.value = _vec3(np.round(np.asarray(p, dtype=float), 4))
        self._force_gizmo_pose(p, q)

    def _set_md(self, key: str, handle: viser.GuiMarkdownHandle, text: str) -> None:
        if self._shown_text.get(key) != text:
            self._shown_text[key] = text
            handle.content = text

    def refresh_role(self) -> None:
        """Enable or disable inputs after a change of operator, pause or scenario."""
        loop = self.app.loop
        op = self.app.seat.is_operator(self.id)
        scen = loop.scenario_active
        recording = loop.recording
        role: tuple[Any, ...] = (
            op, scen, recording, loop.paused, self.app.seat.free, loop.eps_source,
            self.app.seat.operator,
        )
        if role == self._role:
            return
        self._role = role
        free = self.app.seat.free
        if op:
            text = "**You are the operator.** Drag the gizmo or type a target."
        elif free and self.app.access.required:
            text = ("**Nobody is operating.** Type the operator token and press "
                    "*Take control* to drive the robot.")
        elif free:
            text = "**Nobody is operating.** Press *Take control* to drive the robot."
        else:
            text = f"**Watching** (client {self.app.seat.operator} is operating)."
        self._set_md("role", self.role_md, text)
        self.take_btn.visible = not op
        self.take_btn.disabled = not free
        self.token_in.visible = self.app.access.required and not op
        self.token_in.disabled = not free
        self.release_btn.visible = op
        h: Any
        for h in (self.target, self.snap_btn, self.v_y, self.eps_source, self.slip_noise):
            h.disabled = (not op) or scen
        self.eps.disabled = (not op) or scen or loop.eps_source != "manual"
        for h in (self.pause_btn, self.reset_btn, self.scenario_btn, self.kp, self.ko,
                  self.file_name):
            h.disabled = not op
        self.rec_start.disabled = (not op) or recording
        self.rec_stop.disabled = (not op) or not recording
        self.gizmo.visible = op and not scen
        self.pause_btn.label = "Resume" if loop.paused else "Pause"
        self.pause_btn.icon = viser.Icon.PLAYER_PLAY if loop.paused else viser.Icon.PLAYER_PAUSE
        self.scenario_btn.label = "Stop scenario" if scen else "Play paper scenario"

    def sync(self, activation: tuple[float, float], status_due: bool) -> None:
        """Show the loop's current values (the loop may change them: hold, scenario)."""
        loop = self.app.loop
        cmd = loop.command
        self.refresh_role()
        self._show_target(cmd.p_world_target, cmd.q_world_target)
        # With an automatic source the slider shows the live (read-only) value.
        eps = cmd.eps if loop.eps_source == "manual" else round(float(loop.latest.eps), 2)
        if eps != self._shown_eps:
            self._shown_eps = float(eps)
            self.eps.value = self._shown_eps
        if self.slip_noise.value != loop.slip_noise:
            self.slip_noise.value = loop.slip_noise
        if self.eps_source.value != loop.eps_source:
            self.eps_source.value = loop.eps_source
        if cmd.v_y != self._shown_v_y:
            self._shown_v_y = float(cmd.v_y)
            self.v_y.value = self._shown_v_y
        gains = (float(loop.gains.kp), float(loop.gains.ko))
        if gains != self._shown_gains and not self.app.seat.is_operator(self.id):
            self._shown_gains = gains
            self.kp.value, self.ko.value = gains
        pa, aa = round(100 * activation[0]), round(100 * activation[1])
        if self._shown_text.get("act") != f"{pa}/{aa}":
            self._shown_text["act"] = f"{pa}/{aa}"
            self.activation_md.content = (
                f"Active: **platform {pa} %** (blue) · **arm {aa} %** (orange)"
            )
            self.platform_bar.value = float(pa)
            self.arm_bar.value = float(aa)
        if status_due:
            self._sync_status()

    def _sync_status(self) -> None:
        loop, app = self.app.loop, self.app
        reach = app.reach
        show = reach is not None and reach.out_of_reach and not loop.paused
        self.reach_md.visible = show
        if show and reach is not None:
            self._set_md(
                "reach", self.reach_md,
                f"**Target out of reach**: |e_p| = {reach.error:.3f} m has not shrunk for "
                f"{reach.window:.0f} s (beyond the arm's reach, at a joint limit, or not "
                "reachable with this ε).",
            )
        prog = loop.scenario_progress()
        self.scenario_md.visible = prog is not None
        if prog is not None:
            name, el, dur = prog
            self._set_md("scen", self.scenario_md, f"Playing *{name}*: {el:.1f} / {dur:.0f} s")
        st: RecordingStatus | None = loop.recording_status()
        if st is None:
            text = "Not recording."
        elif st.active:
            m, s = divmod(st.elapsed, 60.0)
            text = (
                f"**● REC** `{st.path.name}` {int(m):02d}:{s:04.1f} · "
                f"{format_bytes(st.bytes_written)} · {st.n_written} states"
            )
        elif st.error:
            text = (
                f"**Recording stopped** `{st.path.name}`: the {st.n_written} states written "
                f"({format_bytes(st.bytes_written)}) stay readable."
            )
        else:
            text = (
                f"Saved `{st.path.name}`: {st.n_written} states, "
                f"{format_bytes(st.bytes_written)}"
            )
        if st is not None and st.error:
            text += f"\n\n**Recording failed:** {st.error}"
        self._set_md("rec", self.rec_md, text)
        self.download_btn.disabled = app.last_recording is None or (
            st is not None and st.active and app.last_recording == st.path
        )
        stats = app.loop_stats()
        latest = loop.latest
        text = (
            f"t = {latest.t:.2f} s{' (paused)' if loop.paused else ''}  \n"
            f"rate **{stats.rate_achieved:.1f}** / {stats.rate_target:.0f} Hz  \n"
            f"step median {stats.step_median_ms:.3f} ms · p99 {stats.step_p99_ms:.3f} ms  \n"
            f"late {stats.late_steps} · dropped {stats.dropped_steps} · "
            f"viewers {len(app.views)}  \n"
            f"control thread: {loop.scheduling}"
        )
        if loop.last_error:
            text += f"  \n**Step error:** {loop.last_error}"
        self._set_md("stats", self.stats_md, text)


# --------------------------------------------------------------------------------------
# The application
# --------------------------------------------------------------------------------------


def default_loop(rate: float, realtime: bool = True) -> ControlLoop:
    """The served loop: the default simulation with the velocity limits of
    :class:`~mmteleop.control.limits.VelocityLimits` on, so that no target (too far, too high,
    beyond the arm's reach) can command more than a real robot could do; plots and
    trails sampled at 20 Hz; the loop in real-time mode where permitted (``realtime``:
    ``SCHED_FIFO`` and CPUs kept awake, see :class:`~mmteleop.runtime.loop.ControlLoop`)."""
    from mmteleop.control.limits import VelocityLimits
    from mmteleop.sim.simulation import Simulation

    sim = Simulation()
    sim.set_velocity_limits(VelocityLimits())
    return ControlLoop(sim, rate=rate, history_rate=20.0, realtime=realtime)


PIECE_SECONDS = 1.5e-4
"""About the longest a piece of a display update holds the GIL [s]: a piece starts only
if it ends before the control thread wakes up (:meth:`ControlLoop.yield_to_step`)."""
FLUSH_SECONDS = 6e-4
"""What a display frame leaves viser's event loop before the next step [s]: the frame's
messages are released right after a step, so that serialising and sending them to every
browser (the event loop holds the GIL for that) mostly happens between two steps."""

SWITCH_INTERVAL = 5e-4
"""``sys.setswitchinterval`` while the app serves [s] (Python's default: 5 ms).

A thread that wants the GIL asks its holder to let go after this long. The control
thread wakes 1000 times a second and finds the GIL held by the display thread or
viser's event loop whenever they are busy; every such wake-up waits up to this long
(plus the holder's way to its next bytecode boundary) before the step can start.
Measured (served bench, 1 kHz, 8 viewers, real-time mode): 0.5 ms gave 99.84-99.88 %
on time, 50 us no better (99.66-99.95 %), 10 us much worse (94 %: GIL churn). Shorter
intervals also switch threads inside viser's thread-unsafe ``asyncio.Event.set`` from
other threads more often (a ``RuntimeError: deque mutated during iteration`` seen once
in CI at 50 us), so the longer one stays."""


class TeleopApp:
    """The live teleoperation server: control loop + viser scene + per-client controls.

    Args:
        host: Interface to listen on.
        port: TCP port.
        rate: Control rate [Hz].
        record: Start recording to this file at once (its folder also receives the
            recordings started from the page); None: recordings go to ``./runs``.
        display_rate: Scene update rate [Hz].
        plot_rate: Plot and trail update rate [Hz].
        client_rate: Rate at which each browser's own controls are brought up to date
            [Hz] (the browsers take turns, a few per display frame).
        loop: Use this loop instead of building one (tests).
        token: Operator token needed to take control (None: anybody may, and the first
            client to connect becomes the operator). See :mod:`mmteleop.runtime.access`.
        access: Use this access check instead of building one from ``token`` (tests).
        realtime: Real-time mode of the control loop where permitted (ignored when
            ``loop`` is given: that loop's own setting applies); see
            :class:`~mmteleop.runtime.loop.ControlLoop`.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        rate: float = 200.0,
        record: Path | None = None,
        *,
        display_rate: float = 30.0,
        plot_rate: float = 10.0,
        client_rate: float = 10.0,
        loop: ControlLoop | None = None,
        token: str | None = None,
        access: OperatorAccess | None = None,
        realtime: bool = True,
    ) -> None:
        # The control thread shares the GIL with viser and the display thread: a short
        # switch interval bounds how long it waits for the GIL (SWITCH_INTERVAL).
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL))
        self.loop = loop or default_loop(rate, realtime=realtime)
        self.access = access or OperatorAccess(token)
        self.seat = OperatorSeat(auto_assign=not self.access.required)
        self.reach: ReachCheck | None = None
        self.recordings_dir = Path(record).parent if record is not None else Path("runs")
        self.last_recording: Path | None = None
        self.display_rate = float(display_rate)
        self.plot_rate = float(plot_rate)
        self.client_rate = float(client_rate)
        self.views: dict[int, _ClientView] = {}
        self._views_lock = threading.Lock()
        # Browsers connecting together build their controls one after the other (viser
        # calls _on_connect from its thread pool): fewer threads fighting for the GIL.
        self._build_lock = threading.Lock()
        self._stats_cache: tuple[float, LoopStats] | None = None
        self._stop = threading.Event()
        self._closed = False
        self._display_thread: threading.Thread | None = None

        # Open the recording before serving anything: a file that cannot be written is
        # an error at start, not a server left running.
        if record is not None:
            path = self.loop.start_recording(Path(record))
            logger.info("recording to %s", path)
            # An existing file is never overwritten: say where the session really goes.
            print(f"mmteleop: recording to {path}", flush=True)
        _warm_icons()
        try:
            self.server = viser.ViserServer(host=host, port=port, label="mmteleop",
                                            verbose=False)
        except BaseException:
            self.loop.stop()
            raise
        self.server.gui.configure_theme(
            control_width="large", show_share_button=False, brand_color=(31, 119, 180),
        )
        self.server.initial_camera.position = (0.35, -1.85, 1.15)
        self.server.initial_camera.look_at = (0.95, 0.25, 0.42)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self.server.gui.add_markdown(
            "**mmteleop** — weighted motion and shape control of a mobile manipulator. "
            "One slider **ε** moves the work from the platform (0) to the arm (1).",
            order=0,
        )
        sim = self.loop.sim
        self.scene = RobotScene(self.server, sim.model.urdf_path, sim.model.joint_names)
        panel = self.server.gui.add_panel()
        with panel.add_tab("Live plots (last 20 s)", viser.Icon.CHART_LINE):
            self.plots = PlotPanel(self.server.gui)
        panel.dock_left()
        panel.set_width(430)
        self._weights = sim.controller.settings.weights
        # The display thread yields the GIL to the control thread around its steps.
        self.scene.pace = self.plots.pace = self._pace

        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        _freeze_heap()
        self.loop.start()

    @property
    def port(self) -> int:
        """The TCP port actually served."""
        return self.server.get_port()

    def _pace(self, need: float = PIECE_SECONDS) -> None:
        self.loop.yield_to_step(need)

    def loop_stats(self) -> LoopStats:
        """The loop's statistics for the status panels, computed at most 4 times a
        second (percentiles over the whole window: not once per browser)."""
        now = time.monotonic()
        cached = self._stats_cache
        if cached is None or now - cached[0] > 0.25:
            cached = self._stats_cache = (now, self.loop.stats())
        return cached[1]

    # ------------------------------------------------------------ clients

    def _on_connect(self, client: viser.ClientHandle) -> None:
        operator = self.seat.connect(client.client_id)
        logger.info("client %d connected%s", client.client_id, " (operator)" if operator else "")
        with self._build_lock:
            view = _ClientView(self, client)
        with self._views_lock:
            self.views[client.client_id] = view
        self.refresh_roles()

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._views_lock:
            self.views.pop(client.client_id, None)
        self.access.forget(client.client_id)
        if self.seat.disconnect(client.client_id):
            # Dead-man: hold the current pose, velocities zero from the next step.
            self.loop.release_operator()
            logger.info("operator %d left: holding, control is free", client.client_id)
        self.refresh_roles()

    def notify_all(self, title: str, body: str, color: Any = "red") -> None:
        """Pop a notification in every connected browser."""
        with self._views_lock:
            views = list(self.views.values())
        for v in views:
            v.notify(title, body, color=color)

    def refresh_roles(self) -> None:
        """Re-evaluate every client's enabled inputs."""
        with self._views_lock:
            views = list(self.views.values())
        for v in views:
            try:
                v.refresh_role()
            except Exception:  # a client racing its disconnect
                logger.debug("refresh of client %d failed", v.id, exc_info=True)

    # ------------------------------------------------------------ display loop

    def _frame(self, k: int) -> None:
        """One display frame. The work is spread over frames (plots and trails on
        alternate frames, each browser's controls on every ``display/client_rate``-th
        frame, browsers staggered) so that no frame holds the GIL for long; every part
        is sent as one atomic batch (one wake-up of viser's event loop, not one per
        value)."""
        loop = self.loop
        state = loop.latest
        cmd = loop.command
        activation = section_activation(state.eps, self._weights)
        every = max(1, round(self.display_rate / self.plot_rate))
        plots_due = k % every == 0
        trails_due = k % every == 1 % every
        status_every = max(1, round(self.display_rate / 2.0))
        status_due = k % status_every == 0
        snap = loop.history.snapshot() if plots_due or trails_due or status_due else None
        if status_due:
            failed = loop.reap_failed_recording()
            if failed is not None:
                self.last_recording = failed.path
                self.notify_all("Recording stopped", failed.error or "unknown error")
            if snap is not None:
                self.reach = reach_check(snap)
        with self._views_lock:
            views = list(self.views.values())
        sync_every = max(1, round(self.display_rate / self.client_rate))
        status_n = max(1, round(self.client_rate / 2.0))  # the status text at ~2 Hz
        due = [(v, ((k + i) // sync_every) % status_n == 0)
               for i, v in enumerate(views) if (k + i) % sync_every == 0]
        # Everything (shared scene and plots, each browser's controls) is released
        # together, right after a step (the last pace): one burst of viser's event loop.
        with contextlib.ExitStack() as batch:
            batch.enter_context(self.server.atomic())
            self.scene.update(state, activation, (cmd.p_world_target, cmd.q_world_target))
            if snap is not None and trails_due:
                self.scene.update_trails(snap)
            if snap is not None and plots_due:
                self.plots.update(snap)
            for v, status in due:
                self._pace()
                try:
                    batch.enter_context(v.client.atomic())
                    v.sync(activation, status)
                except Exception:
                    logger.debug("sync of client %d failed", v.id, exc_info=True)
            self._pace(FLUSH_SECONDS)

    def run_forever(self) -> None:
        """Update the page at the display rate until :meth:`close` (or Ctrl-C)."""
        self._display_thread = threading.current_thread()
        period = 1.0 / self.display_rate
        k = 0
        next_t = time.perf_counter()
        while not self._stop.is_set():
            try:
                self._frame(k)
            except Exception:
                logger.exception("display update failed")
            k += 1
            next_t += period
            delay = next_t - time.perf_counter()
            if delay < -period:
                next_t = time.perf_counter()
                delay = 0.0
            self._stop.wait(max(0.0, delay))

    def close(self) -> None:
        """Stop the loop (finalising any recording) and the server; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        th = self._display_thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=2.0)
        status = self.loop.stop()
        if status is not None:
            logger.info(
                "recording finalised: %s (%d states)", status.path, status.n_written
            )
            self.last_recording = status.path
        self.server.stop()
        sys.setswitchinterval(self._switch_interval)


def serve(
    host: str = "127.0.0.1",
    port: int = 8080,
    rate: float = 200.0,
    record: Path | None = None,
    token: str | None = None,
    realtime: bool = True,
) -> None:
    """Serve the live teleoperation page; blocks until Ctrl-C (or SIGTERM).

    On a loopback ``host`` anybody who opens the page may take control (unless a
    ``token`` is given). On any other interface taking control needs the operator
    token: ``token``, or a random one generated and printed here.

    Args:
        host: Interface to listen on.
        port: TCP port.
        rate: Control rate [Hz] (up to 1 kHz and beyond on a quiet machine).
        record: Record the session to this MCAP file from the start.
        token: Operator token (see above).
        realtime: Real-time scheduling of the control thread and CPUs kept awake
            while it runs, where permitted (``ControlLoop(realtime=True)``).
    """
    generated = token is None and not is_loopback_host(host)
    if generated:
        token = generate_token()
    if not is_loopback_host(host):
        print(
            f"mmteleop: warning: listening on {host}, reachable from the network; anybody "
            "can watch, taking control needs the operator token (the connection is plain "
            "HTTP, not encrypted: use a trusted network or a tunnel)",
            file=sys.stderr, flush=True,
        )
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host

    def banner(app: Any) -> list[str]:
        lines = [f"operator token: {token}"] if generated else []
        return [*lines, f"open http://{shown}:{app.port}  (Ctrl-C or SIGTERM to stop)"]

    serve_until_stopped(
        lambda: TeleopApp(host=host, port=port, rate=rate, record=record, token=token,
                          realtime=realtime),
        banner, "mmteleop",
    )
