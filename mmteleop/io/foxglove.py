"""Foxglove's own channels in a recording, so that its 3D panel draws the robot and target.

Beside :data:`~mmteleop.state.STATE_TOPIC`, a recorder given :class:`FoxgloveChannels`
writes, JSON-encoded with Foxglove's published JSON Schemas (``@foxglove/schemas``
2.1.0, vendored in ``foxglove_schemas/``):

* :data:`TF_TOPIC` ``foxglove.FrameTransforms``, at :attr:`~FoxgloveChannels.tf_rate`
  (50 Hz): every URDF joint's ``parent -> child`` transform (``world`` is the root;
  the platform is the chain ``world -> base_x_link -> base_y_link -> base_link``) and
  ``world -> target`` (the desired pose ``x_rd``);
* :data:`SCENE_TOPIC` ``foxglove.SceneUpdate``, at the start and every
  :attr:`~FoxgloveChannels.scene_period` (so that a seek finds it): one frame-locked
  entity per link holding its URDF shapes (boxes, cylinders, spheres; a mesh as a model
  by file URL), and a target marker (axes and a ball) locked to ``target``;
* :data:`JOINTS_TOPIC` ``foxglove.JointStates`` at the rate of ``/tf``: positions of
  the 11 coordinates (eq. 2-3) and the velocities applied.

Every message's ``timestamp`` is its log time (the wall clock: the recording's start
plus ``t``); the simulated time is in the state messages. Runs in the recorder's writer
thread; the URDF's transforms are recomputed from the recorded configuration
(:class:`~mmteleop.robot.tree.RobotTree`), independently of the controller's kinematics.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from mmteleop.io.mcap_writer import McapWriter, Pace, no_pace
from mmteleop.quaternion import quat_from_matrix
from mmteleop.robot.joints import ARM_JOINTS, BASE_JOINTS
from mmteleop.robot.tree import LinkShape, RobotTree, TreeJoint
from mmteleop.state import StepState

__all__ = [
    "FOXGLOVE_TOPICS",
    "JOINTS_TOPIC",
    "SCENE_TOPIC",
    "TARGET_FRAME",
    "TF_TOPIC",
    "FoxgloveChannels",
    "foxglove_schema",
]

TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
JOINTS_TOPIC = "/joint_states"
FOXGLOVE_TOPICS = frozenset({TF_TOPIC, SCENE_TOPIC, JOINTS_TOPIC})
"""The topics :class:`FoxgloveChannels` writes."""
TARGET_FRAME = "target"
"""Frame of the desired pose ``x_rd``, child of the URDF's root."""
_SCHEMA_DIR = Path(__file__).with_name("foxglove_schemas")
_FOREVER = {"sec": 0, "nsec": 0}
_TARGET_AXIS_LENGTH = 0.15
_TARGET_RGBA = (1.0, 0.55, 0.0, 0.6)
_NEED_PER_MESSAGE = 6e-5
"""About how long building one ``/tf`` message holds the GIL [s] (announced to pace)."""


@cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """Foxglove's JSON Schema of ``foxglove.<name>`` (``FrameTransforms``, ...)."""
    return json.loads((_SCHEMA_DIR / f"{name}.json").read_text(encoding="utf-8"))


def _time(log_time: int) -> dict[str, int]:
    return {"sec": log_time // 10**9, "nsec": log_time % 10**9}


def _vector(v: Sequence[float] | np.ndarray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat_xyzw(R: np.ndarray) -> dict[str, float]:
    w, x, y, z = quat_from_matrix(R).tolist()
    return {"x": x, "y": y, "z": z, "w": w}


def _pose(T: np.ndarray) -> dict[str, Any]:
    return {"position": _vector(T[:3, 3]), "orientation": _quat_xyzw(T[:3, :3])}


def _colour(rgba: Sequence[float]) -> dict[str, float]:
    return {"r": float(rgba[0]), "g": float(rgba[1]), "b": float(rgba[2]), "a": float(rgba[3])}


def _entity(log_time: int, frame: str, entity_id: str) -> dict[str, Any]:
    """An empty, frame-locked, never-expiring ``foxglove.SceneEntity``."""
    return {
        "timestamp": _time(log_time), "frame_id": frame, "id": entity_id,
        "lifetime": _FOREVER, "frame_locked": True, "metadata": [], "arrows": [],
        "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [],
        "texts": [], "models": [],
    }


def _add_shape(entity: dict[str, Any], shape: LinkShape, urdf_dir: Path) -> None:
    pose, colour = _pose(shape.T_link_shape), _colour(shape.rgba)
    if shape.kind == "box":
        entity["cubes"].append({"pose": pose, "size": _vector(shape.size), "color": colour})
    elif shape.kind == "sphere":
        entity["spheres"].append({"pose": pose, "size": _vector(shape.size), "color": colour})
    elif shape.kind == "cylinder":
        entity["cylinders"].append({"pose": pose, "size": _vector(shape.size),
                                    "bottom_scale": 1.0, "top_scale": 1.0, "color": colour})
    elif shape.kind == "mesh":
        path = Path(shape.mesh.removeprefix("file://"))
        url = shape.mesh if "://" in shape.mesh and not shape.mesh.startswith("file://") else (
            (path if path.is_absolute() else urdf_dir / path).resolve().as_uri())
        entity["models"].append({"pose": pose, "scale": _vector(shape.size), "color": colour,
                                 "override_color": False, "url": url, "media_type": "",
                                 "data": ""})


def _target_entity(log_time: int) -> dict[str, Any]:
    """Axes (x red, y green, z blue) and a ball, locked to :data:`TARGET_FRAME`."""
    entity = _entity(log_time, TARGET_FRAME, "target")
    rotations = (np.eye(3), np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
                 np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]))
    colours = ((0.9, 0.1, 0.1, 1.0), (0.1, 0.8, 0.1, 1.0), (0.1, 0.3, 0.95, 1.0))
    for R, rgba in zip(rotations, colours, strict=True):  # an arrow points along its x
        T = np.eye(4)
        T[:3, :3] = R
        entity["arrows"].append({
            "pose": _pose(T), "shaft_length": 0.8 * _TARGET_AXIS_LENGTH,
            "shaft_diameter": 0.01, "head_length": 0.2 * _TARGET_AXIS_LENGTH,
            "head_diameter": 0.025, "color": _colour(rgba),
        })
    entity["spheres"].append({"pose": _pose(np.eye(4)), "size": _vector((0.05,) * 3),
                              "color": _colour(_TARGET_RGBA)})
    return entity


def _qmul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Hamilton product of quaternions ``(w, x, y, z)``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


class _JointPose:
    """One joint's ``parent -> child`` transform as translation and quaternion, in plain
    floats (a /tf message has a dozen: numpy's per-call cost would dominate)."""

    def __init__(self, joint: TreeJoint) -> None:
        self.name, self.parent, self.child = joint.name, joint.parent, joint.child
        T = joint.T_parent_joint
        self.translation = tuple(float(v) for v in T[:3, 3])
        self.rotation = tuple(quat_from_matrix(T[:3, :3]).tolist())
        self.R = T[:3, :3].tolist()
        self.axis = tuple(float(v) for v in joint.axis)
        self.kind = joint.kind

    def pose(self, value: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """``(translation xyz, rotation wxyz)`` of ``T_parent_joint * motion(value)``."""
        ax, ay, az = self.axis
        if self.kind in ("revolute", "continuous"):
            s = math.sin(0.5 * value)
            return self.translation, _qmul(self.rotation, (math.cos(0.5 * value), ax * s,
                                                            ay * s, az * s))
        if self.kind == "prismatic":
            R, t = self.R, self.translation
            d = (ax * value, ay * value, az * value)
            return tuple(t[i] + R[i][0] * d[0] + R[i][1] * d[1] + R[i][2] * d[2]
                         for i in range(3)), self.rotation
        return self.translation, self.rotation


class FoxgloveChannels:
    """The Foxglove channels of a recording (see the module doc); for ``Recorder(channels=)``.

    Args:
        urdf_path: The robot's URDF; defaults to the embedded robot's.
        joint_names: Names of the 11 coordinates ``[x, y, phi, q1 .. q8]`` in the URDF;
            defaults to the embedded robot's.
        tf_rate: Rate of ``/tf`` and ``/joint_states`` [Hz] (decimated from the states).
        scene_period: Period of ``/scene`` [s].
    """

    def __init__(self, urdf_path: str | Path | None = None,
                 joint_names: Sequence[str] | None = None, *, tf_rate: float = 50.0,
                 scene_period: float = 1.0) -> None:
        if not (tf_rate > 0 and math.isfinite(tf_rate)):
            raise ValueError(f"tf_rate must be a positive number of Hz, got {tf_rate!r}")
        if not (scene_period > 0 and math.isfinite(scene_period)):
            raise ValueError(f"scene_period must be a positive number of s, got {scene_period!r}")
        self.tree = RobotTree(urdf_path)
        self._joints = tuple(_JointPose(j) for j in self.tree.joints)
        self._scene: dict[str, Any] | None = None
        self.joint_names = tuple(joint_names) if joint_names is not None else (
            BASE_JOINTS + ARM_JOINTS)
        self.tf_rate = float(tf_rate)
        self.scene_period = float(scene_period)
        self._pace: Pace = no_pace
        self._ids: dict[str, int] = {}
        self._next_tf = 0
        self._next_scene = 0
        self._last_t = -math.inf

    def register(self, writer: McapWriter, pace: Pace = no_pace) -> None:
        """Register the three schemas and channels with ``writer``."""
        self._pace = pace
        for topic, name in ((TF_TOPIC, "FrameTransforms"), (SCENE_TOPIC, "SceneUpdate"),
                            (JOINTS_TOPIC, "JointStates")):
            data = json.dumps(foxglove_schema(name), separators=(",", ":")).encode()
            schema_id = writer.register_schema(f"foxglove.{name}", "jsonschema", data)
            self._ids[topic] = writer.register_channel(topic, "json", schema_id)

    def messages(self, states: Sequence[StepState], t: np.ndarray, log_times: Sequence[int]
                 ) -> Iterator[tuple[int, list[int], list[bytes]]]:
        """The ``/tf``, ``/joint_states`` and ``/scene`` messages due in a batch of states.

        A state is due on ``/tf`` when its ``t`` enters a new period of ``1/tf_rate``
        (every 20th state of a 1-kHz run); a ``t`` that runs backwards restarts the count.
        States with a non-finite configuration or target are skipped.
        """
        tf: tuple[list[int], list[bytes]] = ([], [])
        joints: tuple[list[int], list[bytes]] = ([], [])
        scene: tuple[list[int], list[bytes]] = ([], [])
        for state, time_s, log_time in zip(states, t.tolist(), log_times, strict=True):
            if time_s < self._last_t:
                self._next_tf = self._next_scene = 0
            self._last_t = time_s
            if math.floor(time_s / self.scene_period + 1e-6) >= self._next_scene:
                self._next_scene = math.floor(time_s / self.scene_period + 1e-6) + 1
                scene[0].append(log_time)
                scene[1].append(orjson.dumps(self.scene_update(log_time)))
            slot = math.floor(time_s * self.tf_rate + 1e-6)
            if slot < self._next_tf or not _finite(state):
                continue
            self._next_tf = slot + 1
            self._pace(_NEED_PER_MESSAGE)
            tf[0].append(log_time)
            tf[1].append(orjson.dumps(self.frame_transforms(state, log_time)))
            joints[0].append(log_time)
            joints[1].append(orjson.dumps(self.joint_states(state, log_time)))
        for topic, (times, datas) in ((TF_TOPIC, tf), (JOINTS_TOPIC, joints),
                                      (SCENE_TOPIC, scene)):
            if times:
                yield self._ids[topic], times, datas

    def _values(self, state: StepState) -> dict[str, float]:
        q = np.concatenate([state.base, state.q]).tolist()
        return dict(zip(self.joint_names, q, strict=True))

    def frame_transforms(self, state: StepState, log_time: int) -> dict[str, Any]:
        """The ``foxglove.FrameTransforms`` of ``state``: every joint, and the target."""
        stamp = _time(log_time)
        values = self._values(state)
        transforms = []
        for joint in self._joints:
            (tx, ty, tz), (w, x, y, z) = joint.pose(values.get(joint.name, 0.0))
            transforms.append({
                "timestamp": stamp, "parent_frame_id": joint.parent,
                "child_frame_id": joint.child, "translation": {"x": tx, "y": ty, "z": tz},
                "rotation": {"x": x, "y": y, "z": z, "w": w},
            })
        w, x, y, z = (float(v) for v in state.q_world_target)
        transforms.append({
            "timestamp": stamp, "parent_frame_id": self.tree.root,
            "child_frame_id": TARGET_FRAME, "translation": _vector(state.p_world_target),
            "rotation": {"x": x, "y": y, "z": z, "w": w},
        })
        return {"transforms": transforms}

    def joint_states(self, state: StepState, log_time: int) -> dict[str, Any]:
        """The ``foxglove.JointStates`` of ``state``: positions, and the arm's velocities.

        The platform's coordinates get no velocity (its inputs are ``v_x, omega``, eq. 5).
        """
        joints: list[dict[str, Any]] = [
            {"name": name, "position": value} for name, value in self._values(state).items()
        ]
        for joint, dq in zip(joints[len(BASE_JOINTS):], state.dq.tolist(), strict=True):
            joint["velocity"] = dq
        return {"timestamp": _time(log_time), "joints": joints}

    def scene_update(self, log_time: int) -> dict[str, Any]:
        """The ``foxglove.SceneUpdate`` of the robot's shapes and the target marker.

        Built once; later calls only restamp it.
        """
        if self._scene is None:
            self._scene = self._build_scene()
        stamp = _time(log_time)
        for entity in self._scene["entities"]:
            entity["timestamp"] = stamp
        return self._scene

    def _build_scene(self) -> dict[str, Any]:
        log_time = 0
        entities: dict[str, dict[str, Any]] = {}
        urdf_dir = self.tree.urdf_path.parent
        for shape in self.tree.shapes:
            entity = entities.setdefault(shape.link, _entity(log_time, shape.link,
                                                             f"robot/{shape.link}"))
            _add_shape(entity, shape, urdf_dir)
        return {"deletions": [], "entities": [*entities.values(), _target_entity(log_time)]}


def _finite(state: StepState) -> bool:
    return bool(np.isfinite(state.base).all() and np.isfinite(state.q).all()
                and np.isfinite(state.p_world_target).all()
                and np.isfinite(state.q_world_target).all())
