"""Tests of :mod:`mmteleop.io.foxglove`: Foxglove's own channels in a recording.

The schemas the messages are checked against are the ones published in the npm package
``@foxglove/schemas`` 2.1.0, vendored under tests/data/foxglove_schemas (see LICENSE).
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import re
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from _robots import HAS_ERD
from mcap.reader import make_reader

from mmteleop.io import Recorder, read_recording
from mmteleop.io.foxglove import (
    JOINTS_TOPIC,
    MESHES_TOPIC,
    SCENE_TOPIC,
    TARGET_FRAME,
    TF_TOPIC,
    FoxgloveChannels,
    foxglove_robot,
    foxglove_schema,
)
from mmteleop.io.foxglove_scene import resolve_mesh
from mmteleop.io.mesh_glb import glb_from_triangles, read_stl
from mmteleop.robot.joints import EE_FRAME
from mmteleop.robot.shipped import robot_description
from mmteleop.robot.tree import RobotTree
from mmteleop.sim.scenario import paper_scenario, reach_scenario, run_scenario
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


# ---------------------------------------------------------------- any robot (issue 22)

def _record(path: Path, sim, duration: float, dt: float = 0.001):  # noqa: ANN001, ANN202
    """``duration`` s of the reach scenario on ``sim``'s robot with the Foxglove channels
    the command line writes (:func:`foxglove_robot`); the messages by topic, decoded."""
    scenario = dataclasses.replace(reach_scenario(sim), duration=duration)
    with Recorder(path, sim.metadata(), dt=dt, start_ns=START_NS,
                  channels=[FoxgloveChannels(robot=foxglove_robot(sim))]) as rec:
        states = run_scenario(scenario, dt=dt, sim=sim, on_step=rec.write)
    assert rec.error is None
    by_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            by_topic.setdefault(channel.topic, []).append(
                (schema.name, schema.data, message.log_time, json.loads(message.data)))
    return sim.description, states, by_topic, dt


def _state_at(states: list[StepState], dt: float, log_time: int) -> StepState:
    return states[round((log_time - START_NS) / (dt * 1e9))]


@pytest.fixture(scope="module")
def tiago_recorded(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """1.2 s of TIAGo's reach scenario at 1 kHz (the platform drives): description,
    states, messages by topic."""
    if not HAS_ERD:
        pytest.skip('needs the robots extra: pip install -e ".[robots]"')
    sim = Simulation.for_robot(robot_description("tiago"))
    return _record(tmp_path_factory.mktemp("fox") / "tiago.mcap", sim, 1.2)


_STL_FACETS = ((0, 0, 0), (0.1, 0, 0), (0, 0.05, 0)), ((0, 0, 0), (0, 0.05, 0), (0, 0, 0.08))


def _ascii_stl() -> str:
    lines = ["solid tip"]
    for facet in _STL_FACETS:
        lines += ["  facet normal 0 0 1", "    outer loop"]
        lines += [f"      vertex {x:g} {y:g} {z:g}" for x, y, z in facet]
        lines += ["    endloop", "  endfacet"]
    return "\n".join([*lines, "endsolid tip"]) + "\n"


def _generated_robot(folder: Path) -> Path:
    """A TOML robot of a URDF written here: differential base with a locked continuous
    wheel, a prismatic lift and a 3-joint arm, boxes, a cylinder and an ASCII STL mesh
    (by ``package://``)."""
    (folder / "gen" / "meshes").mkdir(parents=True)
    (folder / "gen" / "meshes" / "tip.stl").write_text(_ascii_stl(), encoding="ascii")

    def joint(name: str, kind: str, parent: str, child: str, xyz: str, axis: str) -> str:
        limit = ('<limit lower="-2.5" upper="2.5" effort="5" velocity="1.5"/>'
                 if kind == "revolute" else '<limit lower="0" upper="0.3" effort="5" '
                 'velocity="0.1"/>' if kind == "prismatic" else "")
        return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
                f'<child link="{child}"/><origin xyz="{xyz}" rpy="0 0.1 0"/>'
                f'<axis xyz="{axis}"/>{limit}</joint>')

    box = '<visual><geometry><box size="0.4 0.3 0.2"/></geometry></visual>'
    cylinder = ('<visual><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.03" '
                'length="0.2"/></geometry></visual>')
    mesh = ('<visual><geometry><mesh filename="package://gen/meshes/tip.stl" '
            'scale="1 1 1"/></geometry><material name="red"><color rgba="1 0 0 1"/>'
            '</material></visual>')
    urdf = "\n".join([
        '<?xml version="1.0"?>', '<robot name="gen">',
        f'<link name="base">{box}</link>', f'<link name="wheel">{cylinder}</link>',
        f'<link name="lift">{box}</link>', f'<link name="a1">{cylinder}</link>',
        f'<link name="a2">{cylinder}</link>', f'<link name="a3">{mesh}</link>',
        '<link name="tool"/>',
        joint("wheel_joint", "continuous", "base", "wheel", "0 0.2 0.1", "0 1 0"),
        joint("lift_joint", "prismatic", "base", "lift", "0 0 0.3", "0 0 1"),
        joint("a1_joint", "revolute", "lift", "a1", "0.1 0 0.2", "0 0 1"),
        joint("a2_joint", "revolute", "a1", "a2", "0 0 0.2", "0 1 0"),
        joint("a3_joint", "revolute", "a2", "a3", "0.25 0 0", "0 1 0"),
        '<joint name="tool_joint" type="fixed"><parent link="a3"/><child link="tool"/>'
        '<origin xyz="0.15 0 0" rpy="0.3 0 0"/></joint>', "</robot>"])
    (folder / "gen" / "gen.urdf").write_text(urdf, encoding="utf-8")
    toml = folder / "gen.toml"
    toml.write_text(
        'urdf = "gen/gen.urdf"\nframe = "tool"\n\n[base]\nkind = "differential"\n\n'
        '[[section]]\nname = "lift"\njoints = ["lift_joint"]\n\n[[section]]\nname = "arm"\n'
        'joints = ["a1_joint", "a2_joint", "a3_joint"]\n\n[home]\nwheel_joint = 0.7\n'
        'lift_joint = 0.1\na2_joint = 0.6\na3_joint = -0.9\n', encoding="utf-8")
    return toml


@pytest.fixture(scope="module")
def generated_recorded(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """0.6 s of a generated TOML robot's reach scenario at 500 Hz."""
    folder = tmp_path_factory.mktemp("gen")
    sim = Simulation.for_robot(robot_description(_generated_robot(folder)))
    return _record(folder / "gen.mcap", sim, 0.6, dt=0.002)


@pytest.fixture(params=["tiago", "generated"])
def described(request: pytest.FixtureRequest):  # noqa: ANN201
    return request.getfixturevalue(f"{request.param}_recorded")


def test_a_described_robots_messages_validate_against_foxgloves_schemas(described) -> None:  # noqa: ANN001
    by_topic = described[2]
    schemas = {**TOPIC_SCHEMAS, MESHES_TOPIC: "SceneUpdate"}
    assert set(by_topic) == {STATE_TOPIC, *schemas}
    for topic, name in schemas.items():
        schema = published_schema(name)
        validator = jsonschema.validators.validator_for(schema)(schema)
        assert by_topic[topic], topic
        for schema_name, schema_data, _, data in by_topic[topic]:
            assert schema_name == f"foxglove.{name}"
            assert json.loads(schema_data) == schema
            validator.validate(data)
    entity = published_schema("SceneUpdate")["properties"]["entities"]["items"]
    for topic in (SCENE_TOPIC, MESHES_TOPIC):
        for *_, data in by_topic[topic]:
            for e in data["entities"]:
                assert set(e) == _properties(entity) and e["frame_locked"] is True
                for kind in ("cubes", "cylinders", "spheres", "models"):
                    item = entity["properties"][kind]["items"]
                    assert all(set(p) == _properties(item) for p in e[kind])


def test_a_described_robots_tf_tree_has_every_link_under_world(described) -> None:  # noqa: ANN001
    desc, _, by_topic, _ = described
    tree = RobotTree(desc.urdf_path)
    links = {j.parent for j in tree.joints} | {j.child for j in tree.joints}
    for *_, data in by_topic[TF_TOPIC][::10]:
        children = [t["child_frame_id"] for t in data["transforms"]]
        assert len(children) == len(set(children))  # a tree: one parent per frame
        assert set(children) == links | {TARGET_FRAME}
        by_child = {t["child_frame_id"]: t for t in data["transforms"]}
        assert by_child[tree.root]["parent_frame_id"] == "world"
        for link in links:  # every link's chain ends at world
            frame = link
            while frame != "world":
                frame = by_child[frame]["parent_frame_id"]
    home = desc.home_map
    first = by_topic[TF_TOPIC][0][3]["transforms"]
    for joint in tree.joints:  # locked joints (head, hand, wheels) sit at home
        if joint.name in desc.locked:
            (t,) = [t for t in first if t["child_frame_id"] == joint.child]
            T = _matrix(t["translation"], t["rotation"])
            assert np.abs(T - joint.transform(home[joint.name])).max() < 1e-12, joint.name


def test_a_described_robots_tf_chain_reproduces_the_recorded_end_effector_pose(
        described) -> None:  # noqa: ANN001
    """world -> ... -> the operating frame composed from /tf against the controller's
    end-effector pose (Pinocchio's reduced model, not the URDF walk that made /tf)."""
    desc, states, by_topic, dt = described
    tf = by_topic[TF_TOPIC]
    assert [lt for _, _, lt, _ in tf] == [START_NS + k * 20_000_000 for k in range(len(tf))]
    n_checked = 0
    for _, _, log_time, data in tf[::7]:
        state = _state_at(states, dt, log_time)
        T = _chain(data["transforms"], desc.frame)
        R_ee = _matrix({"x": 0, "y": 0, "z": 0}, dict(zip("wxyz", state.q_world_ee)))[:3, :3]
        assert np.abs(T[:3, 3] - state.p_world_ee).max() < 1e-9
        assert np.abs(T[:3, :3] - R_ee).max() < 1e-9
        target = _chain(data["transforms"], TARGET_FRAME)
        assert np.abs(target[:3, 3] - state.p_world_target).max() < 1e-12
        n_checked += 1
    assert n_checked >= 5
    root = RobotTree(desc.urdf_path).root
    moved = [_chain(d["transforms"], root)[:2, 3] for *_, d in (tf[0], tf[-1])]
    assert np.linalg.norm(moved[1] - moved[0]) > 0.005  # the platform did drive


def test_a_described_robots_joint_states_are_its_section_joints(described) -> None:  # noqa: ANN001
    desc, states, by_topic, dt = described
    for _, _, log_time, data in by_topic[JOINTS_TOPIC][::5]:
        state = _state_at(states, dt, log_time)
        assert [j["name"] for j in data["joints"]] == list(desc.joints)
        assert [j["position"] for j in data["joints"]] == state.q.tolist()
        assert [j["velocity"] for j in data["joints"]] == state.dq.tolist()


def test_a_described_robots_meshes_are_embedded_once(described) -> None:  # noqa: ANN001
    """The meshes' scene once, every mesh as glTF binary equal to its STL (read by
    trimesh, turned Z-up to glTF's Y-up); /scene each second without them."""
    trimesh = pytest.importorskip("trimesh")
    desc, _, by_topic, _ = described
    tree = RobotTree(desc.urdf_path)
    (meshes,) = by_topic[MESHES_TOPIC]
    assert meshes[2] == START_NS
    models = [(e["frame_id"], m) for e in meshes[3]["entities"] for m in e["models"]]
    shapes = [s for s in tree.shapes if s.kind == "mesh"]
    assert sorted(f for f, _ in models) == sorted(s.link for s in shapes)
    assert all(m["media_type"] == "model/gltf-binary" and m["url"] == "" for _, m in models)
    link, model = models[-1]
    (shape,) = [s for s in shapes if s.link == link][-1:]
    stl = resolve_mesh(shape.mesh, desc.urdf_path.parent, desc.package_dirs)
    glb = trimesh.load(io.BytesIO(base64.b64decode(model["data"])), file_type="glb",
                       force="mesh", process=False)
    want = trimesh.load(stl, force="mesh", process=False)
    got_tris = np.asarray(glb.vertices)[np.asarray(glb.faces)]
    want_tris = np.asarray(want.vertices)[np.asarray(want.faces)]
    assert np.abs(got_tris - want_tris[..., [0, 2, 1]] * [1, 1, -1]).max() < 1e-6
    assert model["override_color"] is True
    assert [model["color"][c] for c in "rgba"] == list(shape.rgba)
    scene = by_topic[SCENE_TOPIC]
    assert [lt for _, _, lt, _ in scene] == [START_NS + k * 10**9 for k in range(len(scene))]
    assert all(not e["models"] for *_, d in scene for e in d["entities"])
    n = sum(len(e["cubes"]) + len(e["cylinders"]) + len(e["spheres"])
            for e in scene[0][3]["entities"] if e["id"].startswith("robot/"))
    assert n == sum(s.kind != "mesh" for s in tree.shapes)


def test_an_ascii_stl_becomes_the_same_triangles_in_glb() -> None:
    trimesh = pytest.importorskip("trimesh")
    triangles = read_stl(_ascii_stl().encode())
    assert np.array_equal(triangles, np.array(_STL_FACETS, dtype=np.float32))
    glb = trimesh.load(io.BytesIO(glb_from_triangles(triangles)), file_type="glb",
                       force="mesh", process=False)
    assert len(glb.vertices) == 4 and len(glb.faces) == 2  # the shared corners once
    got = np.asarray(glb.vertices)[np.asarray(glb.faces)]
    assert np.abs(got - triangles[..., [0, 2, 1]] * [1, 1, -1]).max() == 0.0
    with pytest.raises(ValueError, match="not an STL"):
        read_stl(b"hello")
