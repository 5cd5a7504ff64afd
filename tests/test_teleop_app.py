"""Unit tests of the app's display pieces that need a viser server but no browser."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import numpy as np
import pytest
import viser
from viser.extras import ViserUrdf

from app.teleop_app import POSE_TOLERANCE, UrdfPoser, load_urdf
from mmteleop.params import DEFAULT_URDF_PATH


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


def test_app_runs_its_loop_as_asked() -> None:
    """``realtime=False`` (``mmteleop serve --no-realtime``): a normally scheduled
    control thread, and the status panel says how it is scheduled."""
    import time

    from app.teleop_app import TeleopApp

    app = TeleopApp(host="127.0.0.1", port=_free_port(), rate=200.0, realtime=False)
    try:
        deadline = time.monotonic() + 5.0
        while app.loop.step_count < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert app.loop.scheduling == "normal"
        assert not app.loop.realtime
    finally:
        app.close()
