"""Foxglove's own channels in a recording, so that its 3D panel draws the robot and target.

Beside :data:`~mmteleop.state.STATE_TOPIC`, a recorder given :class:`FoxgloveChannels`
writes, JSON-encoded with Foxglove's published JSON Schemas (``@foxglove/schemas``
2.1.0, vendored in ``foxglove_schemas/``), for any robot
(:class:`~mmteleop.io.foxglove_robot.FoxgloveRobot`: the embedded one, TIAGo, PR2, a
``FILE.toml``):

* :data:`TF_TOPIC` ``foxglove.FrameTransforms``, at :attr:`~FoxgloveChannels.tf_rate`
  (50 Hz): every URDF joint's ``parent -> child`` transform (fixed, movable, locked at
  home; ``world`` is the root: the embedded robot's platform is the chain
  ``world -> base_x_link -> base_y_link -> base_link``, a URDF without base joints
  hangs under ``world -> ROOT``, the virtual planar base) and ``world -> target`` (the
  desired pose ``x_rd``);
* :data:`SCENE_TOPIC` ``foxglove.SceneUpdate``, at the start and every
  :attr:`~FoxgloveChannels.scene_period` (so that a seek finds it): one frame-locked
  entity per link holding its URDF boxes, cylinders and spheres, and a target marker
  (axes and a ball) locked to ``target``;
* :data:`MESHES_TOPIC` ``foxglove.SceneUpdate``, once at the start (and after a restart
  of ``t``), only for a URDF with meshes: one frame-locked entity per link holding its
  meshes, embedded (:mod:`mmteleop.io.foxglove_scene`): the bytes are in the file once;
* :data:`JOINTS_TOPIC` ``foxglove.JointStates`` at the rate of ``/tf``: the positions
  of the URDF's base joints (the embedded robot's ``x, y, phi``, eqs. 2-3) and of the
  section joints, and the section joints' velocities.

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

from mmteleop.io.foxglove_robot import FoxgloveRobot, finite, foxglove_robot
from mmteleop.io.foxglove_scene import TARGET_FRAME
from mmteleop.io.mcap_writer import McapWriter, Pace, no_pace
from mmteleop.state import StepState

__all__ = [
    "FOXGLOVE_TOPICS",
    "JOINTS_TOPIC",
    "MESHES_TOPIC",
    "SCENE_TOPIC",
    "TARGET_FRAME",
    "TF_TOPIC",
    "FoxgloveChannels",
    "FoxgloveRobot",
    "foxglove_robot",
    "foxglove_schema",
]

TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
MESHES_TOPIC = "/scene_meshes"
JOINTS_TOPIC = "/joint_states"
FOXGLOVE_TOPICS = frozenset({TF_TOPIC, SCENE_TOPIC, MESHES_TOPIC, JOINTS_TOPIC})
"""The topics :class:`FoxgloveChannels` writes."""
_SCHEMA_DIR = Path(__file__).with_name("foxglove_schemas")
_NEED_PER_MESSAGE = 6e-5
"""About how long building one ``/tf`` message holds the GIL [s] (announced to pace)."""


@cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """Foxglove's JSON Schema of ``foxglove.<name>`` (``FrameTransforms``, ...)."""
    return json.loads((_SCHEMA_DIR / f"{name}.json").read_text(encoding="utf-8"))


class FoxgloveChannels:
    """The Foxglove channels of a recording (see the module doc); for ``Recorder(channels=)``.

    Args:
        urdf_path: The robot's URDF; defaults to the embedded robot's (ignored with
            ``robot``).
        joint_names: Names of the 11 coordinates ``[x, y, phi, q1 .. q8]`` in the URDF;
            defaults to the embedded robot's (ignored with ``robot``).
        tf_rate: Rate of ``/tf`` and ``/joint_states`` [Hz] (decimated from the states).
        scene_period: Period of ``/scene`` [s].
        robot: Any robot (:func:`~mmteleop.io.foxglove_robot.foxglove_robot`), built
            once and shared by the recordings of a loop.
    """

    def __init__(self, urdf_path: str | Path | None = None,
                 joint_names: Sequence[str] | None = None, *, tf_rate: float = 50.0,
                 scene_period: float = 1.0, robot: FoxgloveRobot | None = None) -> None:
        if not (tf_rate > 0 and math.isfinite(tf_rate)):
            raise ValueError(f"tf_rate must be a positive number of Hz, got {tf_rate!r}")
        if not (scene_period > 0 and math.isfinite(scene_period)):
            raise ValueError(f"scene_period must be a positive number of s, got {scene_period!r}")
        self.robot = robot if robot is not None else FoxgloveRobot(urdf_path, joint_names)
        self.tree = self.robot.tree
        self.joint_names = self.robot.joint_names
        self.tf_rate = float(tf_rate)
        self.scene_period = float(scene_period)
        self._pace: Pace = no_pace
        self._ids: dict[str, int] = {}
        self._next_tf = 0
        self._next_scene = 0
        self._meshes_due = True
        self._last_t = -math.inf

    def register(self, writer: McapWriter, pace: Pace = no_pace) -> None:
        """Register the schemas and channels with ``writer`` (the meshes' channel only
        for a URDF with meshes)."""
        self._pace = pace
        topics = [(TF_TOPIC, "FrameTransforms"), (SCENE_TOPIC, "SceneUpdate"),
                  (JOINTS_TOPIC, "JointStates")]
        if self.robot.has_meshes:
            topics.append((MESHES_TOPIC, "SceneUpdate"))
        schema_ids: dict[str, int] = {}
        for topic, name in topics:
            if name not in schema_ids:
                data = json.dumps(foxglove_schema(name), separators=(",", ":")).encode()
                schema_ids[name] = writer.register_schema(f"foxglove.{name}", "jsonschema",
                                                          data)
            self._ids[topic] = writer.register_channel(topic, "json", schema_ids[name])

    def messages(self, states: Sequence[StepState], t: np.ndarray, log_times: Sequence[int]
                 ) -> Iterator[tuple[int, list[int], list[bytes]]]:
        """The ``/tf``, ``/joint_states``, ``/scene`` and meshes' messages due in a batch.

        A state is due on ``/tf`` when its ``t`` enters a new period of ``1/tf_rate``
        (every 20th state of a 1-kHz run); a ``t`` that runs backwards restarts the count
        (and sends the meshes again). States with a non-finite configuration or target
        are skipped.
        """
        tf: tuple[list[int], list[bytes]] = ([], [])
        joints: tuple[list[int], list[bytes]] = ([], [])
        scene: tuple[list[int], list[bytes]] = ([], [])
        meshes: tuple[list[int], list[bytes]] = ([], [])
        for state, time_s, log_time in zip(states, t.tolist(), log_times, strict=True):
            if time_s < self._last_t:
                self._next_tf = self._next_scene = 0
                self._meshes_due = True
            self._last_t = time_s
            if self._meshes_due and MESHES_TOPIC in self._ids:
                self._meshes_due = False
                update = self.robot.mesh_update(log_time, self._pace)
                if update is not None:
                    meshes[0].append(log_time)
                    meshes[1].append(orjson.dumps(update))
            if math.floor(time_s / self.scene_period + 1e-6) >= self._next_scene:
                self._next_scene = math.floor(time_s / self.scene_period + 1e-6) + 1
                scene[0].append(log_time)
                scene[1].append(orjson.dumps(self.scene_update(log_time)))
            slot = math.floor(time_s * self.tf_rate + 1e-6)
            if slot < self._next_tf or not finite(state):
                continue
            self._next_tf = slot + 1
            self._pace(_NEED_PER_MESSAGE)
            tf[0].append(log_time)
            tf[1].append(orjson.dumps(self.frame_transforms(state, log_time)))
            joints[0].append(log_time)
            joints[1].append(orjson.dumps(self.joint_states(state, log_time)))
        for topic, (times, datas) in ((MESHES_TOPIC, meshes), (TF_TOPIC, tf),
                                      (JOINTS_TOPIC, joints), (SCENE_TOPIC, scene)):
            if times:
                yield self._ids[topic], times, datas

    def frame_transforms(self, state: StepState, log_time: int) -> dict[str, Any]:
        """The ``foxglove.FrameTransforms`` of ``state``: every joint, and the target."""
        return self.robot.frame_transforms(state, log_time)

    def joint_states(self, state: StepState, log_time: int) -> dict[str, Any]:
        """The ``foxglove.JointStates`` of ``state``: positions, and the joints' velocities."""
        return self.robot.joint_states(state, log_time)

    def scene_update(self, log_time: int) -> dict[str, Any]:
        """The ``foxglove.SceneUpdate`` of the robot's shapes and the target marker."""
        return self.robot.scene_update(log_time)
