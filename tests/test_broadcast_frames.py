"""Each broadcast window is encoded once and the same bytes go to every viewer that is up
to date (``mmteleop_app._viser_fanout``, issue 24 item 3); what each viewer decodes is
what the page set, a client's own messages reach only it, a late joiner gets the current
scene, and a viser without the names falls back to its own path; a browser's box set
without viser's echo, its gizmo's pose sent every time."""

from __future__ import annotations

import asyncio
import socket
from typing import Any

import pytest
import viser
import zstandard
from _viser_ws import WsClient, decode_frame, wait_until
from viser.infra import _infra

from mmteleop_app import _viser_fanout as fanout
from mmteleop_app import viser_hooks
from mmteleop_app.page import start_server


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _messages(client: WsClient) -> list[dict[str, Any]]:
    return [m for frame in list(client.frames) for m in decode_frame(frame)]


def _positions(client: WsClient, name: str) -> list[tuple[float, ...]]:
    """The positions of node ``name`` the client was sent, in order."""
    return [tuple(m["position"]) for m in _messages(client)
            if m.get("type") == "SetPositionMessage" and m.get("name") == name]


def _frames_with(client: WsClient, name: str) -> list[bytes]:
    return [f for f in list(client.frames)
            if any(m.get("name") == name for m in decode_frame(f))]


def _replayed(client: WsClient) -> bool:
    return any(m.get("type") == "ReplayDoneMessage" for m in _messages(client))


def test_viewers_get_the_same_bytes_and_a_late_joiner_the_current_scene() -> None:
    server = start_server("127.0.0.1", _free_port(), "frames")
    clients: list[WsClient] = []
    try:
        cache = fanout.broadcast_frames(server)
        assert cache is not None and _infra._message_producer is fanout._shared_producer
        node = server.scene.add_frame("/shared", position=(9.0, 0.0, 0.0))
        clients += [WsClient(server.get_port(), keep_frames=True) for _ in range(2)]
        a, b = clients
        assert wait_until(lambda: len(server.get_clients()) == 2, 60.0)
        assert wait_until(lambda: _replayed(a) and _replayed(b), 60.0)
        handles = sorted(server.get_clients().values(), key=lambda h: h.client_id)
        shared_before = cache.shared
        sent = [(float(i), 0.5, -0.25 * i) for i in range(6)]
        for i, p in enumerate(sent):
            with server.atomic():
                node.position = p
                # One client's own node, in the same burst: never to the other one.
                handles[0].scene.add_frame("/mine", position=(float(i), 1.0, 0.0))
            assert wait_until(lambda p=p: all(_positions(c, "/shared")[-1:] == [p]
                                              for c in clients), 60.0)
        # Each viewer decodes exactly what the page set, in order (first the replay's).
        for c in clients:
            assert _positions(c, "/shared") == [(9.0, 0.0, 0.0), *sent]
        # The bytes were encoded once and shared: a viewer's frame of a position is
        # byte for byte the other's (its send timestamp included), which two encodings
        # would not give.
        fa, fb = _frames_with(a, "/shared")[1:], _frames_with(b, "/shared")[1:]  # not replays
        assert len(fa) == len(fb) == len(sent)
        assert fa == fb
        assert cache.shared - shared_before >= len(sent)
        # A client's own messages go to it alone.
        owner = next(c for c in clients if any(m.get("name") == "/mine" for m in _messages(c)))
        other = b if owner is a else a
        assert not any(m.get("name") == "/mine" for m in _messages(other))
        # A late joiner's replay carries the scene as it is now.
        late = WsClient(server.get_port(), keep_frames=True)
        clients.append(late)
        assert wait_until(lambda: _replayed(late), 60.0)
        assert _positions(late, "/shared")[-1] == sent[-1]
        assert any(m.get("type") == "FrameMessage" and m.get("name") == "/shared"
                   for m in _messages(late))
        assert not any(m.get("name") == "/mine" for m in _messages(late))
    finally:
        for c in clients:
            c.close()
        server.stop()


def test_a_cached_window_is_viser_s_own_encoding() -> None:
    """The shared bytes decode to the same messages as viser's producer sends."""
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        node = server.scene.add_frame("/n", position=(1.0, 2.0, 3.0))
        node.wxyz = (0.0, 1.0, 0.0, 0.0)
        buffer = server._websock_server._broadcast_buffer
        window = list(buffer.message_from_id.values())
        sent: list[bytes] = []

        class Socket:
            async def send(self, data: bytes) -> None:
                sent.append(data)
                buffer.set_done()  # one window is enough

        stock = fanout._STOCK.get("producer", _infra._message_producer)
        asyncio.run_coroutine_threadsafe(stock(Socket(), buffer, 99), buffer.event_loop
                                         ).result(30.0)
        ours = fanout.encode_window(window, zstandard.ZstdCompressor(level=1))
        assert len(sent) == 1
        assert decode_frame(ours) == decode_frame(sent[0])
        assert ours[-64:] == sent[0][-64:]  # the binary buffers after the msgpack too
    finally:
        server.stop()


def test_without_its_names_the_page_takes_viser_s_path(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.delattr(_infra, "_append_aligned_buffers")
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    capsys.readouterr()  # viser's banner
    try:
        assert not fanout.frames_available(server)
        assert not fanout.share_broadcast_frames(server)
        assert fanout.broadcast_frames(server) is None
        missing = viser_hooks.missing_hooks(server)
        assert [h.name for h in missing] == ["share_broadcast_frames"]
        viser_hooks.check_hooks(server, "0.0.0.0")  # said, but no reason to refuse
        out = capsys.readouterr().out.strip().splitlines()
        assert len(out) == 1 and "share_broadcast_frames" in out[0]
    finally:
        server.stop()


def test_a_quiet_set_sends_the_value_once_without_the_echo_and_a_forced_pose_always() -> None:
    server = start_server("127.0.0.1", _free_port(), "quiet")
    client: WsClient | None = None
    try:
        client = WsClient(server.get_port(), keep_frames=True)
        assert wait_until(lambda: len(server.get_clients()) == 1, 60.0)
        handle = next(iter(server.get_clients().values()))
        box = handle.gui.add_vector3("box", initial_value=(0.0, 0.0, 0.0))
        gizmo = handle.scene.add_transform_controls("/g")
        echoes: list[Any] = []

        @box.on_update
        async def _(event: Any) -> None:
            echoes.append(event)

        uid = str(box._impl.uuid)

        def updates() -> list[Any]:
            return [m["updates"]["value"] for m in _messages(client)
                    if m.get("type") == "GuiUpdateMessage" and m.get("uuid") == uid]

        fanout.set_quietly(box, (1.0, 2.0, 3.0))
        assert wait_until(lambda: len(updates()) == 1, 60.0)
        # (viser would merge a second update of the box queued before this one left)
        queued = handle._websock_connection.get_message_buffer().message_from_id
        fanout.set_quietly(box, (1.0, 2.0, 3.0))  # unchanged: nothing queued
        assert not any(getattr(m, "uuid", None) == uid for m in list(queued.values()))
        box.value = (4.0, 5.0, 6.0)  # the public setter: sent, and its callback runs
        assert wait_until(lambda: len(updates()) == 2 and len(echoes) == 1, 60.0)
        assert [tuple(v) for v in updates()] == [(1.0, 2.0, 3.0), (4.0, 5.0, 6.0)]
        assert box.value == (4.0, 5.0, 6.0)
        # The gizmo's pose goes out every time, even where viser believes it is.
        for n in (1, 2):
            fanout.force_transform_pose(gizmo, (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0))
            assert wait_until(lambda n=n: _positions(client, "/g").count((0.1, 0.2, 0.3)) == n,
                              60.0)
        assert tuple(gizmo.position) == (0.1, 0.2, 0.3)
    finally:
        if client is not None:
            client.close()
        server.stop()
