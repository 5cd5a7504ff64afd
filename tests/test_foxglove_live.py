"""Tests of :mod:`mmteleop.runtime.foxglove_live`: the loop streamed over Foxglove's
WebSocket protocol, read by a plain client speaking ``foxglove.websocket.v1``."""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path

import jsonschema
import pytest

from mmteleop.exceptions import UsageError
from mmteleop.runtime.commands import SetTarget
from mmteleop.runtime.loop import ControlLoop

foxglove = pytest.importorskip("foxglove")
sync_client = pytest.importorskip("websockets.sync.client")

from mmteleop.runtime.foxglove_live import FoxgloveLive  # noqa: E402

SCHEMAS = Path(__file__).resolve().parent / "data" / "foxglove_schemas"


def _receive_until(ws, predicate, timeout: float = 20.0):  # noqa: ANN001, ANN202
    """The first message (text decoded from JSON, or binary bytes) ``predicate`` accepts."""
    give_up = time.monotonic() + timeout
    while time.monotonic() < give_up:
        raw = ws.recv(timeout=max(0.1, give_up - time.monotonic()))
        message = json.loads(raw) if isinstance(raw, str) else raw
        if predicate(message):
            return message
    raise AssertionError("no such message in time")


def test_a_client_receives_the_loop_as_foxglove_messages() -> None:
    loop = ControlLoop(rate=200.0)
    loop.call(SetTarget([1.3, 0.4, 0.6]))
    loop.start()
    live = FoxgloveLive(loop, port=0).start()
    try:
        with sync_client.connect(f"ws://127.0.0.1:{live.port}",
                                 subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            channels: dict[str, dict] = {}
            wanted = {"/mmteleop/state", "/tf", "/scene", "/joint_states"}

            def advertised(m: object) -> bool:  # the server may advertise in pieces
                if isinstance(m, dict) and m.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
                return wanted <= set(channels)

            _receive_until(ws, advertised)
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
            topics = ("/tf", "/joint_states", "/mmteleop/state")
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": channels[t]["id"]} for i, t in enumerate(topics)]}))
            got: dict[int, dict] = {}
            while len(got) < len(topics):
                data = _receive_until(ws, lambda m: isinstance(m, bytes) and m[0] == 0x01)
                sub, log_time = struct.unpack_from("<IQ", data, 1)
                got[sub] = json.loads(data[13:])
                assert abs(log_time / 1e9 - time.time()) < 60  # the wall clock
        for sub, name in ((0, "FrameTransforms"), (1, "JointStates")):
            schema = json.loads((SCHEMAS / f"{name}.json").read_text())
            jsonschema.validators.validator_for(schema)(schema).validate(got[sub])
        assert {t["child_frame_id"] for t in got[0]["transforms"]} >= {"base_link", "ee",
                                                                       "target"}
        assert got[2]["t"] > 0.0 and len(got[2]["q"]) == 8
        assert live.n_published > 0
    finally:
        live.stop()
        loop.stop()


def test_a_described_robot_streams_its_tree_and_meshes_to_a_late_client() -> None:
    """TIAGo live: /tf reaches its operating frame; the meshes' scene (sent once at start)
    is sent again to a client that subscribes later."""
    from _robots import HAS_ERD

    if not HAS_ERD:
        pytest.skip('needs the robots extra: pip install -e ".[robots]"')
    from mmteleop.robot.shipped import robot_description
    from mmteleop.sim.simulation import Simulation

    loop = ControlLoop(Simulation.for_robot(robot_description("tiago")), rate=100.0)
    loop.start()
    live = FoxgloveLive(loop, port=0)
    live._messages.robot.mesh_update(0)  # converted now: the first round goes out at once
    live.start()
    try:
        give_up = time.monotonic() + 20.0
        while live.n_published < 3 and time.monotonic() < give_up:
            time.sleep(0.05)  # the meshes' first round has gone out to nobody
        with sync_client.connect(f"ws://127.0.0.1:{live.port}", max_size=None,
                                 subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            channels: dict[str, dict] = {}
            wanted = {"/tf", "/scene_meshes"}

            def advertised(m: object) -> bool:
                if isinstance(m, dict) and m.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
                return wanted <= set(channels)

            _receive_until(ws, advertised)
            topics = ("/tf", "/scene_meshes")
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": channels[t]["id"]} for i, t in enumerate(topics)]}))
            got: dict[int, dict] = {}
            give_up = time.monotonic() + 30.0
            while len(got) < len(topics):
                assert time.monotonic() < give_up, f"only subscriptions {sorted(got)} came"
                data = _receive_until(ws, lambda m: isinstance(m, bytes) and m[0] == 0x01)
                got[struct.unpack_from("<I", data, 1)[0]] = json.loads(data[13:])
        schema = json.loads((SCHEMAS / "SceneUpdate.json").read_text())
        jsonschema.validators.validator_for(schema)(schema).validate(got[1])
        assert sum(len(e["models"]) for e in got[1]["entities"]) == 44
        frames = {t["child_frame_id"] for t in got[0]["transforms"]}
        assert {"base_footprint", "arm_tool_link", "target"} <= frames
    finally:
        live.stop()
        loop.stop()


def test_a_port_in_use_is_a_one_line_error() -> None:
    loop = ControlLoop(rate=200.0)
    first = FoxgloveLive(loop, port=0).start()
    try:
        with pytest.raises(UsageError, match="cannot serve Foxglove"):
            FoxgloveLive(loop, port=first.port).start()
    finally:
        first.stop()


def test_serve_refuses_the_pages_own_port_for_foxglove() -> None:
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "mmteleop", "serve", "--port", "8123",
                           "--foxglove-port", "8123"], check=False, capture_output=True,
                          text=True, timeout=120, cwd=SCHEMAS.parents[2])
    assert proc.returncode == 1 and len(proc.stderr.splitlines()) == 1
    assert "is the page's --port" in proc.stderr
