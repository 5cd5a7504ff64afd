"""Tests of :mod:`mmteleop.io.foxglove`: Foxglove's own channels in a recording.

The schemas the messages are checked against are the ones published in the npm package
``@foxglove/schemas`` 2.1.0, vendored under tests/data/foxglove_schemas (see LICENSE).
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from mmteleop.io import Recorder, read_recording
from mmteleop.io.foxglove import (
    JOINTS_TOPIC,
    SCENE_TOPIC,
    TARGET_FRAME,
    TF_TOPIC,
    FoxgloveChannels,
    foxglove_schema,
)
from mmteleop.robot.joints import EE_FRAME
from mmteleop.robot.tree import RobotTree
from mmteleop.sim.scenario import paper_scenario, run_scenario
from mmteleop.sim.simulation import Simulation
from mmteleop.state import STATE_TOPIC, StepState

SCHEMAS = Path(__file__).resolve().parent / "data" / "foxglove_schemas"
TOPIC_SCHEMAS = {TF_TOPIC: "FrameTransforms", SCENE_TOPIC: "SceneUpdate",
                 JOINTS_TOPIC: "JointStates"}
START_NS = 1_797_000_000_000_000_000

def published_schema(name: str) -> dict:
    return json.loads((SCHEMAS / f"{name}.json").read_text(encoding="utf-8"))

@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory
             ) -> tuple[Path, list[StepState], dict[str, list]]:
    """3 s of the paper scenario at 1 kHz (through eps = 0 and 1, so platform and arm
    move), with the Foxglove channels; the messages by topic, decoded."""
    path = tmp_path_factory.mktemp("fox") / "paper.mcap"
    scenario = dataclasses.replace(paper_scenario(), duration=3.0)
    sim = Simulation()
    with Recorder(path, {}, dt=0.001, start_ns=START_NS,
                  channels=[FoxgloveChannels(sim.model.urdf_path)]) as rec:
        states = run_scenario(scenario, dt=0.001, sim=sim, on_step=rec.write)
    assert rec.error is None
    by_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert channel.message_encoding == "json"
            by_topic.setdefault(channel.topic, []).append(
                (schema.name, schema.data, message.log_time, json.loads(message.data)))
    return path, states, by_topic

def test_the_embedded_schemas_are_foxgloves() -> None:
    for name in TOPIC_SCHEMAS.values():
        assert foxglove_schema(name) == published_schema(name)

def test_every_message_validates_against_foxgloves_schema(recorded) -> None:  # noqa: ANN001
    _, _, by_topic = recorded
    assert set(by_topic) == {STATE_TOPIC, *TOPIC_SCHEMAS}
    for topic, name in TOPIC_SCHEMAS.items():
        schema = published_schema(name)
        validator = jsonschema.validators.validator_for(schema)(schema)
        assert by_topic[topic], topic
        for schema_name, schema_data, _, data in by_topic[topic]:
            assert schema_name == f"foxglove.{name}"
            assert json.loads(schema_data) == schema
            validator.validate(data)

def _properties(schema: dict) -> set[str]:
    return set(schema["properties"])

def test_messages_fill_every_field_of_their_schema(recorded) -> None:  # noqa: ANN001
    """The schemas require almost nothing: check that nothing is left out either."""
    _, _, by_topic = recorded
    tf_item = published_schema("FrameTransforms")["properties"]["transforms"]["items"]
    for *_, data in by_topic[TF_TOPIC]:
        assert all(set(t) == _properties(tf_item) for t in data["transforms"])
    entity = published_schema("SceneUpdate")["properties"]["entities"]["items"]
    for *_, data in by_topic[SCENE_TOPIC]:
        for e in data["entities"]:
            assert set(e) == _properties(entity) and e["frame_locked"] is True
            for kind in ("cubes", "cylinders", "spheres", "arrows"):
                item = entity["properties"][kind]["items"]
                assert all(set(p) == _properties(item) for p in e[kind])

def _matrix(translation: dict, rotation: dict) -> np.ndarray:
    """The homogeneous transform of a Foxglove translation and (x, y, z, w) quaternion."""
    x, y, z, w = (rotation[k] for k in "xyzw")
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = [translation[k] for k in "xyz"]
    return T

def _chain(transforms: list[dict], frame: str, root: str = "world") -> np.ndarray:
    by_child = {t["child_frame_id"]: t for t in transforms}
    T = np.eye(4)
    while frame != root:
        t = by_child[frame]
        T = _matrix(t["translation"], t["rotation"]) @ T
        frame = t["parent_frame_id"]
    return T

def test_the_tf_chain_reproduces_the_recorded_end_effector_pose(recorded) -> None:  # noqa: ANN001
    """World -> ... -> ee composed from /tf against the controller's own ee pose (its
    compiled kernel's kinematics, not the URDF walk that made /tf)."""
    _, states, by_topic = recorded
    tf = by_topic[TF_TOPIC]
    assert [lt for _, _, lt, _ in tf] == [START_NS + k * 20_000_000 for k in range(151)]
    for _, _, log_time, data in tf[::5]:
        k = (log_time - START_NS) // 1_000_000
        state = states[k]
        assert all(t["timestamp"] == {"sec": log_time // 10**9, "nsec": log_time % 10**9}
                   for t in data["transforms"])
        T = _chain(data["transforms"], EE_FRAME)
        R_ee = _matrix({"x": 0, "y": 0, "z": 0}, dict(zip("wxyz", state.q_world_ee)))[:3, :3]
        assert np.abs(T[:3, 3] - state.p_world_ee).max() < 1e-9
        assert np.abs(T[:3, :3] - R_ee).max() < 1e-9
        target = _chain(data["transforms"], TARGET_FRAME)
        assert np.abs(target[:3, 3] - state.p_world_target).max() < 1e-12
    moved = [_chain(d["transforms"], "base_link")[:2, 3] for *_, d in (tf[0], tf[-1])]
    assert np.linalg.norm(moved[1] - moved[0]) > 0.05  # the platform did move

def test_joint_states_are_the_recorded_configuration(recorded) -> None:  # noqa: ANN001
    _, states, by_topic = recorded
    for _, _, log_time, data in by_topic[JOINTS_TOPIC][::10]:
        state = states[(log_time - START_NS) // 1_000_000]
        positions = [j["position"] for j in data["joints"]]
        assert positions == [*state.base.tolist(), *state.q.tolist()]
        assert [j["velocity"] for j in data["joints"][3:]] == state.dq.tolist()

def test_the_scene_draws_every_urdf_shape_each_second(recorded) -> None:  # noqa: ANN001
    _, _, by_topic = recorded
    scene = by_topic[SCENE_TOPIC]
    assert [lt for _, _, lt, _ in scene] == [START_NS + k * 10**9 for k in range(4)]
    tree = RobotTree()
    data = scene[0][3]
    robot = [e for e in data["entities"] if e["id"].startswith("robot/")]
    assert {e["frame_id"] for e in robot} == {s.link for s in tree.shapes}
    n = sum(len(e["cubes"]) + len(e["cylinders"]) + len(e["spheres"]) for e in robot)
    assert n == len(tree.shapes) > 20
    (target,) = [e for e in data["entities"] if e["frame_id"] == TARGET_FRAME]
    assert len(target["arrows"]) == 3

def test_the_state_reader_ignores_the_foxglove_channels(recorded) -> None:  # noqa: ANN001
    path, states, _ = recorded
    rec = read_recording(path)
    assert rec.warnings == () and len(rec.states) == len(states)

def test_bad_rates_are_refused() -> None:
    with pytest.raises(ValueError, match="tf_rate"):
        FoxgloveChannels(tf_rate=0.0)
    with pytest.raises(ValueError, match="scene_period"):
        FoxgloveChannels(scene_period=float("nan"))

def _panel_ids(node: object) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict)
    return _panel_ids(node["first"]) + _panel_ids(node["second"])

def test_the_shipped_layout_plots_recorded_fields_and_draws_the_robot() -> None:
    """docs/foxglove-layout.json: every plotted path is a field (and index) of the state
    message; the 3D panel shows /tf and /scene from the URDF's root."""

    layout = json.loads((SCHEMAS.parents[2] / "docs" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    assert sorted(_panel_ids(layout["layout"])) == sorted(panels)
    sizes = {k: (len(v) if isinstance(v, list) else None)
             for k, v in StepState().to_json_dict().items()}
    plotted = set()
    for panel_id, config in panels.items():
        if not panel_id.startswith("Plot!"):
            continue
        for p in config["paths"]:
            m = re.fullmatch(rf"{STATE_TOPIC}\.(\w+)(?:\[(\d)\])?", p["value"])
            assert m is not None, p["value"]
            name, index = m.group(1), m.group(2)
            assert name in sizes and (index is None) == (sizes[name] is None), p["value"]
            assert index is None or int(index) < sizes[name], p["value"]
            plotted.add(name)
    assert {"e_p", "e_o", "v_x", "omega", "dq", "eps"} <= plotted
    (three_d,) = [c for k, c in panels.items() if k.startswith("3D!")]
    assert three_d["followTf"] == RobotTree().root
    assert {TF_TOPIC, SCENE_TOPIC} <= set(three_d["topics"])
