"""mmteleop_app.scene: the closed-form URDF poser and the activation markers (a viser server, no
browser)."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import viser
from viser.extras import ViserUrdf

from mmteleop.robot.params import DEFAULT_URDF_PATH
from mmteleop_app.scene import POSE_TOLERANCE, UrdfPoser, load_urdf


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    srv = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        yield srv
    finally:
        srv.stop()


def _frames(viser_urdf: ViserUrdf) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(np.array(f.wxyz, float), np.array(f.position, float))
            for f in viser_urdf._joint_frames]


def test_urdf_poser_matches_update_cfg(server: viser.ViserServer) -> None:
    """The closed-form poser puts every joint frame where viser's own update_cfg
    (yourdfpy + trimesh) puts it, at random configurations of the embedded robot."""
    urdf = load_urdf(DEFAULT_URDF_PATH)
    fast = ViserUrdf(server, urdf_or_path=urdf, root_node_name="/fast")
    truth = ViserUrdf(server, urdf_or_path=load_urdf(DEFAULT_URDF_PATH),
                      root_node_name="/truth")
    n = len(fast.get_actuated_joint_names())
    poser = UrdfPoser(fast, urdf, np.zeros(n))
    assert poser.fast  # the embedded robot has only joints it handles
    rng = np.random.default_rng(3)
    for _ in range(5):
        cfg = rng.uniform(-1.5, 1.5, n)
        assert poser.update(cfg)
        truth.update_cfg(cfg)
        for (w, p), (w_ref, p_ref) in zip(_frames(fast), _frames(truth), strict=True):
            assert np.allclose(p, p_ref, rtol=0.0, atol=1e-9)
            # q and -q are the same rotation.
            assert min(np.abs(w - w_ref).max(), np.abs(w + w_ref).max()) < 1e-9


def test_urdf_poser_sends_only_what_moved(server: viser.ViserServer) -> None:
    urdf = load_urdf(DEFAULT_URDF_PATH)
    vu = ViserUrdf(server, urdf_or_path=urdf, root_node_name="/idle")
    n = len(vu.get_actuated_joint_names())
    poser = UrdfPoser(vu, urdf, np.zeros(n))
    calls: list[int] = []
    cfg = np.zeros(n)
    assert not poser.update(cfg, pace=lambda: calls.append(1))
    assert calls == []  # nothing moved: nothing sent, no pause for the loop
    cfg[2] += 0.5 * POSE_TOLERANCE
    assert not poser.update(cfg, pace=lambda: calls.append(1))
    cfg[[1, 4]] += 0.3
    assert poser.update(cfg, pace=lambda: calls.append(1))
    assert len(calls) == 2  # one pace per joint sent


def _world_position(scene_nodes: dict[str, Any], name: str, local: np.ndarray) -> np.ndarray:
    """World position of ``local`` in node ``name``, composing its ancestors' poses."""
    from viser.transforms import SE3, SO3

    T = SE3.identity()
    parts = name.split("/")
    for k in range(2, len(parts) + 1):
        node = scene_nodes.get("/".join(parts[:k]))
        if node is not None:
            T = T @ SE3.from_rotation_and_translation(
                SO3(np.asarray(node.wxyz, float)), np.asarray(node.position, float))
    return np.asarray(T.apply(local), float)


def test_activation_markers_follow_the_robot(server: viser.ViserServer) -> None:
    """The embedded robot drawn from its description like every other: the ring and the
    joint spheres ride on the URDF's frames (no messages of their own), and sit where
    Pinocchio puts the platform (on the ground) and every section joint."""
    import pinocchio as pin

    from mmteleop.robot.shipped import embedded_description
    from mmteleop_app.robot_scene import DescribedRobotScene

    desc = embedded_description()
    scene = DescribedRobotScene(server, desc)
    nodes = {f.name: f for f in scene.urdf._joint_frames}
    pm = pin.buildModelFromUrdf(str(DEFAULT_URDF_PATH))
    pd = pm.createData()
    spheres = [h for i, h in scene.markers if i > 0]
    assert len(spheres) == len(desc.joints) == 8
    names = list(scene.urdf.get_actuated_joint_names())
    rng = np.random.default_rng(5)
    for _ in range(3):  # the poser is what update() calls: it moves the URDF's frames
        cfg = rng.uniform(-2, 2, len(names))
        scene.poser.update(cfg)
        q = np.array([cfg[names.index(pm.names[j])] for j in range(1, pm.njoints)])
        pin.forwardKinematics(pm, pd, q)
        for handle, joint in zip(spheres, desc.joints, strict=True):
            p = _world_position(nodes, handle.name, np.asarray(handle.position, float))
            assert np.allclose(p, pd.oMi[pm.getJointId(joint)].translation, atol=1e-9)
        halo = _world_position(nodes, scene.platform_halo.name,
                               np.asarray(scene.platform_halo.position, float))
        x, y = cfg[names.index("base_x")], cfg[names.index("base_y")]
        assert np.allclose(halo, [x, y, 0.008], atol=1e-9)
