"""The private viser hooks install on the pinned viser, and a missing one is said and
refused off loopback (``mmteleop_app.viser_hooks``; issue 23, item 6)."""

from __future__ import annotations

import logging
import re
import socket
from pathlib import Path

import pytest
import viser
from _viser_ws import WsClient, wait_until
from packaging.specifiers import SpecifierSet
from viser._messages import GuiUpdateMessage
from viser.infra import _infra

from mmteleop.exceptions import UsageError
from mmteleop_app import _viser_fanout as fanout
from mmteleop_app import _viser_private as private
from mmteleop_app import noise, viser_hooks
from mmteleop_app.page import start_server

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_pin_is_the_tested_range_and_the_installed_viser_is_in_it() -> None:
    pins = re.findall(r'^\s*"(viser[^"]*)",', (ROOT / "pyproject.toml").read_text(), re.M)
    assert pins == [f"viser{viser_hooks.TESTED_VISER}"]
    assert viser.__version__ in SpecifierSet(viser_hooks.TESTED_VISER)


def test_every_guard_installs_on_the_pinned_viser_for_a_real_client(
        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
    server = start_server("127.0.0.1", _free_port(), "hooks")
    try:
        assert viser_hooks.missing_hooks(server) == []
        ws = server._websock_server
        # The server's own guards, installed by start_server.
        assert type(ws._broadcast_buffer.message_event).__name__.startswith("ThreadSafe")
        assert all(cb != server.gui._handle_gui_updates
                   for cb in ws._incoming_handlers[GuiUpdateMessage])
        # Each broadcast window encoded once for every viewer (issue 24).
        assert fanout.broadcast_frames(server) is not None
        assert _infra._message_producer is fanout._shared_producer
        client = WsClient(server.get_port())
        try:
            assert wait_until(lambda: len(server.get_clients()) == 1)
            handle = next(iter(server.get_clients().values()))
            # Each per-client guard took effect (not merely returned True).
            conn = ws._live_connections[handle.client_id]
            limit = getattr(conn.protocol, "max_message_size",
                            getattr(conn.protocol, "max_size", None))
            assert limit == noise.MAX_FRAME_BYTES
            buffer = handle._websock_connection.get_message_buffer()
            assert type(buffer.message_event).__name__.startswith("ThreadSafe")
            table = handle._websock_connection._incoming_handlers[GuiUpdateMessage]
            assert all(cb != handle.gui._handle_gui_updates for cb in table)
            # And the hooks the page installs later say they installed.
            assert private.remote_address(server, handle.client_id) == "127.0.0.1"
            assert private.on_ack(server, lambda cid, uuid: None)
            assert private.gate_broadcast(server, _no_wait)
            assert private.transfer_pending(handle, "none") is False
        finally:
            client.close()
    finally:
        server.stop()
    assert "did not install" not in caplog.text
    assert "lacks the private names" not in caplog.text


async def _no_wait(client_id: int) -> None:
    return None


def _without_connections(server: viser.ViserServer) -> None:
    del server._websock_server._live_connections


def test_a_missing_guard_is_one_line_and_refused_off_loopback(
        capsys: pytest.CaptureFixture[str]) -> None:
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        _without_connections(server)
        missing = viser_hooks.missing_hooks(server)
        assert [h.name for h in missing] == ["cap_incoming_frames, remote_address"]
        with pytest.raises(UsageError) as refused:
            viser_hooks.check_hooks(server, "0.0.0.0")
        msg = str(refused.value)
        assert "\n" not in msg and "cap_incoming_frames" in msg and "64-KiB" in msg
        assert "refusing to serve on 0.0.0.0" in msg
        capsys.readouterr()
        viser_hooks.check_hooks(server, "127.0.0.1")  # loopback: said, not refused
        out = capsys.readouterr().out.strip().splitlines()
        assert len(out) == 1 and "cap_incoming_frames" in out[0]
    finally:
        server._websock_server._live_connections = {}
        server.stop()


def test_a_probe_that_raises_counts_as_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(server: viser.ViserServer) -> bool:
        raise RuntimeError("another viser")

    hook = viser_hooks.Hook("x", "y", boom)
    monkeypatch.setattr(viser_hooks, "HOOKS", (*viser_hooks.HOOKS, hook))
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        assert viser_hooks.missing_hooks(server) == [hook]
    finally:
        server.stop()
