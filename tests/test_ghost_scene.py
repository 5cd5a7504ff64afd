"""The ghosts in the live app (a viser server, no browser): drawn, labelled, plotted."""

from __future__ import annotations

import socket
import time
from typing import Any

import numpy as np
import pytest

from mmteleop.runtime.commands import AddGhost, ClearGhosts, SetEps, SetTarget


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture()
def app() -> Any:
    from mmteleop_app.teleop import TeleopApp

    app = TeleopApp(host="127.0.0.1", port=_free_port(), rate=200.0, realtime=False)
    try:
        yield app
    finally:
        app.close()


def _wait(cond: Any, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)
    return bool(cond())


def test_a_ghost_is_drawn_posed_and_plotted(app: Any) -> None:
    from mmteleop_app.ghost_plots import overlay_labels
    from mmteleop_app.ghost_scene import ghost_hex

    loop = app.loop
    loop.call(SetEps(0.0))
    loop.call(SetTarget(np.array([1.45, 0.55, 0.50])))
    loop.call(AddGhost("exact-pinv"))
    assert _wait(lambda: len(loop.history) > 5 and len(loop.ghosts.ghosts[0].history) > 5)
    for k in range(4):
        app._frame(k)
    assert app.ghost_scene.drawn == ["exact-pinv"]
    slot = app.ghost_scene._slots[0]
    assert slot.label.text == "ghost: exact-pinv" and slot.robot.show_visual
    # drawn behind the robot: back faces only, no shadows (each of the ghost's meshes)
    from mmteleop_app._viser_private import urdf_meshes

    meshes = urdf_meshes(slot.robot)
    assert len(meshes) >= 5 and all(
        m.side == "back" and not m.cast_shadow and not m.receive_shadow for m in meshes)
    handles = app.plots.handles
    assert overlay_labels(handles[0].series) == ["|e_p| exact-pinv"]
    assert overlay_labels(handles[1].series) == ["|e_v| exact-pinv"]
    assert overlay_labels(handles[2].series) == ["v_x exact-pinv"]
    assert overlay_labels(handles[3].series) == ["|q̇| exact-pinv"]
    assert handles[0].series[-1]["stroke"] == ghost_hex(0)
    for h in handles:
        assert len(h.data) == len(h.series)
    # The ghost's own errors, not the robot's: at eps = 0 its arm fixes the Z error.
    # (The charts are decimated to each 0.5-s bucket's min and max: the last point shown
    # lies within the ghost's |e_p| over its last second, not necessarily the last value.)
    ghost_ep = handles[0].data[-1]
    snap = loop.ghosts.ghosts[0].history.snapshot()
    recent = np.linalg.norm(snap.e_p[snap.t >= snap.t[-1] - 1.0], axis=1)
    assert recent.min() - 1e-3 <= ghost_ep[-1] <= recent.max() + 1e-3
    loop.call(ClearGhosts())
    every = max(1, round(app.display_rate / app.plot_rate))
    assert _wait(lambda: len(loop.history) > 6)  # the window moved on: the charts resend
    app._frame(2 * every)  # a frame that updates the plots
    assert app.ghost_scene.drawn == [] and not slot.robot.show_visual
    assert overlay_labels(handles[0].series) == []


def test_a_described_robots_ghost_follows_its_state(tmp_path) -> None:  # noqa: ANN001
    """A generated arm on a holonomic base (no base joints in its URDF): its ghost hangs
    under a frame that carries the base pose, its joints take the state's q."""
    import viser
    from _robots import holonomic_arm_description

    from mmteleop.sim.simulation import Command, Simulation
    from mmteleop_app.ghost_scene import GhostScene

    desc = holonomic_arm_description(tmp_path)
    sim = Simulation.for_robot(desc)
    p0, quat = sim.ee_pose()
    state = None
    for _ in range(200):  # eps = 0: only the base moves, 0.3 m ahead
        state = sim.step(0.01, Command(p0 + np.array([0.3, 0.1, 0.0]), quat, 0.0))
    assert state is not None and np.linalg.norm(state.base[:2]) > 0.1
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        scene = GhostScene(server, desc)
        scene.update([("exact-pinv", state)])
        assert scene.drawn == ["exact-pinv"]
        slot = scene._slots[0]
        np.testing.assert_allclose(slot.base_frame.position, (*state.base[:2], 0.0), atol=1e-6)
        np.testing.assert_allclose(slot._cfg[[i for i, _ in slot._index]],
                                   state.q[[k for _, k in slot._index]])
        # its label just above its own end effector, the next ghost's above that
        from mmteleop_app.ghost_scene import LABEL_LIFT

        np.testing.assert_allclose(slot.label.position,
                                   state.p_world_ee + [0.0, 0.0, LABEL_LIFT], atol=1e-6)
    finally:
        server.stop()
