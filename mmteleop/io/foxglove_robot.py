"""What Foxglove's channels need of one robot, built once: its frames, joints and scenes.

:class:`FoxgloveRobot` turns a :class:`~mmteleop.state.StepState` into the
``foxglove.FrameTransforms`` of every URDF link and the ``foxglove.JointStates`` of its
coordinates, for any robot:

* the embedded robot (``FoxgloveRobot()``): the URDF's own planar base joints
  ``base_x, base_y, base_yaw`` take ``state.base``, ``joint_1 .. joint_8`` ``state.q``;
* a described robot (:meth:`FoxgloveRobot.from_description`, docs/robots.md): the
  section joints take ``state.q`` in input order, the URDF's base joints (if it names
  them) ``state.base``; a URDF without base joints gets the virtual planar base
  ``world -> root`` = ``Trans(x, y, 0) Rz(phi)`` (as :class:`mmteleop.model.RobotModel` puts in
  front of it; the identity for a fixed base); every other movable joint (locked) sits
  at its home value; fixed joints at their origin.

Everything that does not move with the state (fixed and locked joints) is computed once
here, so a ``/tf`` message costs one dictionary per transform. The URDF is walked with
:class:`~mmteleop.robot.tree.RobotTree` (no Pinocchio): independent of the controller's
kinematics.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.io.foxglove_scene import (
    TARGET_FRAME,
    mesh_scene,
    restamp,
    shape_scene,
    time_dict,
    vector,
)
from mmteleop.quaternion import quat_from_matrix
from mmteleop.robot.description import RobotDescription
from mmteleop.robot.joints import ARM_JOINTS, BASE_JOINTS
from mmteleop.robot.tree import RobotTree, TreeJoint
from mmteleop.state import StepState

__all__ = ["WORLD_FRAME", "FoxgloveRobot", "foxglove_robot"]

WORLD_FRAME = "world"
"""The parent of a virtual planar base (the embedded URDF's own root is ``world`` too)."""
_Pose = tuple[tuple[float, ...], tuple[float, ...]]


def _qmul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Hamilton product of quaternions ``(w, x, y, z)``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


class _JointPose:
    """One joint's ``parent -> child`` transform as translation and quaternion, in plain
    floats (a /tf message has dozens: numpy's per-call cost would dominate)."""

    def __init__(self, joint: TreeJoint) -> None:
        self.name, self.parent, self.child = joint.name, joint.parent, joint.child
        T = joint.T_parent_joint
        self.translation = tuple(float(v) for v in T[:3, 3])
        self.rotation = tuple(quat_from_matrix(T[:3, :3]).tolist())
        self.R = T[:3, :3].tolist()
        self.axis = tuple(float(v) for v in joint.axis)
        self.kind = joint.kind

    def pose(self, value: float) -> _Pose:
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


def _transform(parent: str, child: str, pose: _Pose) -> dict[str, Any]:
    """A ``foxglove.FrameTransform`` without its timestamp (set per message)."""
    (tx, ty, tz), (w, x, y, z) = pose
    return {"timestamp": None, "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": tx, "y": ty, "z": tz},
            "rotation": {"x": x, "y": y, "z": z, "w": w}}


class FoxgloveRobot:
    """A robot's frames, joints and scenes for Foxglove (see the module doc).

    Args:
        urdf_path: The URDF; defaults to the embedded robot's.
        joint_names: The URDF joints of ``[*state.base, *state.q]`` (the embedded
            robot's 11 coordinates by default), or, with ``virtual_base``, of ``state.q``.
        virtual_base: The URDF has no base joints: ``state.base`` poses its root in
            :data:`WORLD_FRAME`.
        locked: Positions of other movable joints [rad, m]; a joint in neither is at 0.
        package_dirs: Folders that resolve the URDF's ``package://`` meshes.
    """

    def __init__(self, urdf_path: str | Path | None = None,
                 joint_names: Sequence[str] | None = None, *, virtual_base: bool = False,
                 locked: Mapping[str, float] | None = None,
                 package_dirs: Sequence[str] = ()) -> None:
        self.tree = RobotTree(urdf_path)
        names = tuple(joint_names) if joint_names is not None else BASE_JOINTS + ARM_JOINTS
        self.virtual_base = virtual_base
        self.n_base = 0 if virtual_base else len(BASE_JOINTS)
        """Leading :attr:`joint_names` that are the base's (no velocity in /joint_states)."""
        self.joint_names = names
        self.package_dirs = tuple(package_dirs)
        if virtual_base:
            self.world = WORLD_FRAME if self.tree.root != WORLD_FRAME else "map"
        else:
            self.world = self.tree.root
        locked = dict(locked or {})
        index = {name: k for k, name in enumerate(names)}
        # (_JointPose, index into the values) for the moving joints, a ready transform
        # for the others
        self._plan: list[tuple[_JointPose, int] | dict[str, Any]] = []
        for joint in self.tree.joints:
            pose = _JointPose(joint)
            k = index.get(joint.name)
            if k is not None and joint.kind in ("revolute", "continuous", "prismatic"):
                self._plan.append((pose, k))
            else:
                self._plan.append(_transform(pose.parent, pose.child,
                                             pose.pose(locked.get(joint.name, 0.0))))
        self._scene: dict[str, Any] | None = None
        self._meshes: dict[str, Any] | None = None
        self._meshes_built = False
        self._lock = threading.Lock()

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without its lock (for a recorder's spawned child)."""
        return {k: v for k, v in self.__dict__.items() if k != "_lock"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    @classmethod
    def from_description(cls, description: RobotDescription) -> FoxgloveRobot:
        """The robot of a description (docs/robots.md)."""
        d = description
        names = (*d.base_joints, *d.joints)
        return cls(d.urdf_path, names, virtual_base=not d.base_joints, locked=d.home_map,
                   package_dirs=d.package_dirs)

    @property
    def has_meshes(self) -> bool:
        """Whether the URDF has meshes (then :meth:`mesh_update` is worth a topic)."""
        return any(s.kind == "mesh" for s in self.tree.shapes)

    def values(self, state: StepState) -> list[float]:
        """The positions of :attr:`joint_names` in ``state``."""
        q = state.q.tolist()
        return q if self.virtual_base else state.base.tolist() + q

    def frame_transforms(self, state: StepState, log_time: int) -> dict[str, Any]:
        """The ``foxglove.FrameTransforms`` of ``state``: every joint, and the target."""
        stamp = time_dict(log_time)
        values = self.values(state)
        transforms = []
        if self.virtual_base:
            x, y, phi = state.base.tolist()
            transforms.append({
                "timestamp": stamp, "parent_frame_id": self.world,
                "child_frame_id": self.tree.root, "translation": {"x": x, "y": y, "z": 0.0},
                "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * phi),
                             "w": math.cos(0.5 * phi)}})
        for step in self._plan:
            if isinstance(step, dict):
                transforms.append({**step, "timestamp": stamp})
                continue
            joint, k = step
            (tx, ty, tz), (w, x, y, z) = joint.pose(values[k])
            transforms.append({
                "timestamp": stamp, "parent_frame_id": joint.parent,
                "child_frame_id": joint.child, "translation": {"x": tx, "y": ty, "z": tz},
                "rotation": {"x": x, "y": y, "z": z, "w": w},
            })
        w, x, y, z = (float(v) for v in state.q_world_target)
        transforms.append({
            "timestamp": stamp, "parent_frame_id": self.world,
            "child_frame_id": TARGET_FRAME, "translation": vector(state.p_world_target),
            "rotation": {"x": x, "y": y, "z": z, "w": w},
        })
        return {"transforms": transforms}

    def joint_states(self, state: StepState, log_time: int) -> dict[str, Any]:
        """The ``foxglove.JointStates`` of ``state``: positions of :attr:`joint_names`,
        and the section joints' velocities.

        A platform's coordinates get no velocity (its inputs are ``v_x, omega``, eq. 5).
        """
        joints: list[dict[str, Any]] = [
            {"name": name, "position": value}
            for name, value in zip(self.joint_names, self.values(state), strict=True)
        ]
        for joint, dq in zip(joints[self.n_base:], state.dq.tolist(), strict=True):
            joint["velocity"] = dq
        return {"timestamp": time_dict(log_time), "joints": joints}

    def scene_update(self, log_time: int) -> dict[str, Any]:
        """The ``foxglove.SceneUpdate`` of the URDF's primitive shapes and the target
        marker. Built once; later calls only restamp it."""
        if self._scene is None:
            self._scene = shape_scene(self.tree)
        return restamp(self._scene, log_time)

    def mesh_update(self, log_time: int, pace: Callable[[float], object] | None = None
                    ) -> dict[str, Any] | None:
        """The ``foxglove.SceneUpdate`` of the URDF's meshes (embedded), or None if it
        has none.

        The first call reads and converts the meshes (tenths of a second for TIAGo):
        call it from a thread that may take that long; ``pace`` is called before each
        mesh (:data:`~mmteleop.io.mcap_writer.Pace`).
        """
        with self._lock:
            if not self._meshes_built:
                self._meshes = mesh_scene(self.tree, self.package_dirs, pace)
                self._meshes_built = True
        return None if self._meshes is None else restamp(self._meshes, log_time)


def finite(state: StepState) -> bool:
    """Whether ``state``'s configuration and target are finite (else no ``/tf``)."""
    return bool(np.isfinite(state.base).all() and np.isfinite(state.q).all()
                and np.isfinite(state.p_world_target).all()
                and np.isfinite(state.q_world_target).all())


def foxglove_robot(sim: Any) -> FoxgloveRobot:
    """The :class:`FoxgloveRobot` of a simulation's robot (``sim.description``), or of
    a loop's :attr:`robot` (which a loop in its own process publishes: issue 23)."""
    return FoxgloveRobot.from_description(sim.description)
