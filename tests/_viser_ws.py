"""A headless viser client for tests: speaks viser's websocket protocol, no browser.

It does what a browser (or a crafted client) can do: connect with the ``viser-v<VERSION>``
subprotocol, send its camera, receive every scene and GUI message, and send GUI updates
and gizmo drags with *any* payload (NaN, wrong types, wrong lengths). Only ever points at
a server the test started on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import viser
import websockets

from mmteleop.bench import VIEWER_CAMERA_MESSAGE, viewers
from mmteleop.bench.viewers import KINDS, WireSplit

CAMERA_MESSAGE = VIEWER_CAMERA_MESSAGE


def decode_frame(data: bytes) -> list[dict[str, Any]]:
    """The messages of one viser websocket frame (zstd-compressed msgpack after two
    little-endian uint64 sizes; binary buffers after it are not decoded)."""
    return list(viewers.decode_frame(data)["messages"])


class Download:
    """One file a :class:`WsClient` received (``keep_files=True``)."""

    def __init__(self, filename: str, part_count: int, size: int) -> None:
        self.filename, self.part_count, self.size = filename, part_count, size
        self.parts: dict[int, bytes] = {}

    @property
    def complete(self) -> bool:
        """True when every announced part arrived."""
        return len(self.parts) == self.part_count

    @property
    def content(self) -> bytes:
        """The parts in order."""
        return b"".join(self.parts[i] for i in range(self.part_count))


class WsClient:
    """One viser client on its own thread and event loop.

    Args:
        port: Port of the viser server on 127.0.0.1.
        read_delay: Seconds to sleep after each received message (a slow viewer);
            ``None`` never reads at all (a stuck viewer).
        keep_files: Decode every frame and keep the file downloads received
            (:attr:`files`, by transfer id).
        ack: Decode every frame, count its bytes per kind (:attr:`by_kind`) and answer
            the server's display acknowledgements as a browser does
            (:class:`mmteleop.bench.viewers.WireSplit`); :attr:`answering` can stop
            the answers later (a browser that stops keeping up).
        keep_gui: Decode every frame and keep the GUI's inputs (:attr:`gui`: label ->
            uuid; :attr:`props`: uuid -> props and value, updates applied), to drive a
            server in another process by its labels.
        keep_frames: Keep every frame's bytes as received (:attr:`frames`).
    """

    def __init__(self, port: int, read_delay: float | None = 0.0,
                 keep_files: bool = False, ack: bool = False, keep_gui: bool = False,
                 keep_frames: bool = False) -> None:
        self.port = port
        self.keep_frames = keep_frames
        self.frames: list[bytes] = []
        self.read_delay = read_delay
        self.keep_files = keep_files
        self.keep_gui = keep_gui
        self.gui: dict[str, str] = {}
        self.props: dict[str, dict[str, Any]] = {}
        self.files: dict[str, Download] = {}
        self.messages = 0
        self.bytes = 0
        self.by_kind = dict.fromkeys(KINDS, 0)
        self.answering = ack
        self._wire = WireSplit() if ack else None
        self._unanswered: list[dict[str, Any]] = []
        self._loop = asyncio.new_event_loop()
        self._ws: Any = None
        self._opened = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"ws-client:{port}")
        self._thread.start()
        if not self._opened.wait(90.0):
            raise TimeoutError("websocket did not open within 90 s")
        if self._error is not None:
            raise self._error

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._main())

    async def _main(self) -> None:
        try:
            self._ws = await websockets.connect(
                f"ws://127.0.0.1:{self.port}",
                subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
                max_size=None, open_timeout=60, close_timeout=2,
            )
            await self._ws.send(msgspec.msgpack.encode(CAMERA_MESSAGE))
        except BaseException as exc:  # reported to the constructor
            self._error = exc
            self._opened.set()
            return
        self._opened.set()
        try:
            while True:
                if self.read_delay is None:
                    await asyncio.sleep(0.05)
                    if self._ws.state.name in ("CLOSING", "CLOSED"):
                        return
                    continue
                msg = await self._ws.recv()
                self.messages += 1
                self.bytes += len(msg)
                if isinstance(msg, bytes):
                    self._keep(msg)
                if self._wire is not None:
                    kinds, replies = self._wire.split(msg)
                    for kind, n in kinds.items():
                        self.by_kind[kind] += n
                    if not self.answering:
                        self._unanswered.extend(replies)
                        continue
                    for reply in replies:
                        await self._ws.send(msgspec.msgpack.encode(reply))
                if self.read_delay:
                    await asyncio.sleep(self.read_delay)
        except (websockets.ConnectionClosed, asyncio.CancelledError, OSError):
            return

    def _keep(self, frame: bytes) -> None:
        if self.keep_frames:
            self.frames.append(frame)
        if self.keep_files:
            self._keep_files(frame)
        if self.keep_gui:
            self._keep_gui(frame)

    def _keep_files(self, frame: bytes) -> None:
        for m in decode_frame(frame):
            if m.get("type") == "FileTransferStartDownload":
                self.files[m["transfer_uuid"]] = Download(m["filename"], m["part_count"],
                                                          m["size_bytes"])
            elif m.get("type") == "FileTransferPart" and m["transfer_uuid"] in self.files:
                self.files[m["transfer_uuid"]].parts[m["part_index"]] = bytes(m["content"])

    def _keep_gui(self, frame: bytes) -> None:
        for m in decode_frame(frame):
            kind, uid = m.get("type", ""), m.get("uuid")
            if not isinstance(uid, str) or not kind.startswith("Gui"):
                continue
            if kind == "GuiUpdateMessage" and uid in self.props:
                self.props[uid].update(m.get("updates", {}))
            elif isinstance(m.get("props"), dict):
                self.props[uid] = {**m["props"], "value": m.get("value")}
                if isinstance(m["props"].get("label"), str):
                    self.gui[m["props"]["label"]] = uid

    def send(self, message: dict[str, Any], timeout: float = 10.0) -> None:
        """Send one message (a dict with ``"type"``), msgpack-encoded as viser expects."""
        data = msgspec.msgpack.encode(message)
        fut = asyncio.run_coroutine_threadsafe(self._ws.send(data), self._loop)
        fut.result(timeout)

    def resume(self) -> None:
        """Answer again, first the requests left unanswered (a browser catching up)."""
        self.answering = True
        pending, self._unanswered = self._unanswered, []
        for reply in pending:
            self.send(reply)

    def gui_update(self, uuid: str, value: Any) -> None:
        """What a browser sends when the user changes a GUI input."""
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    def click(self, uuid: str) -> None:
        """What a browser sends for a button click."""
        self.gui_update(uuid, True)

    def drag(self, name: str, owner: str, poses: list[tuple[Any, Any]], end: bool = True) -> None:
        """Drag a (client-scoped) transform gizmo through ``poses`` of ``(wxyz, position)``."""
        self.send({"type": "TransformControlsDragStartMessage", "name": name, "owner": owner})
        for wxyz, position in poses:
            self.send({"type": "TransformControlsUpdateMessage", "name": name,
                       "wxyz": wxyz, "position": position, "owner": owner})
        if end:
            self.send({"type": "TransformControlsDragEndMessage", "name": name, "owner": owner})

    def close(self, abort: bool = False) -> None:
        """Close the connection: politely, or ``abort`` the TCP connection (a dropped
        network or a killed browser: no close frame)."""
        if self._ws is not None:
            if abort:
                self._loop.call_soon_threadsafe(self._ws.transport.abort)
            else:
                fut = asyncio.run_coroutine_threadsafe(self._ws.close(), self._loop)
                try:
                    fut.result(1.0)
                except Exception:  # the close handshake stalls: drop the connection
                    self._loop.call_soon_threadsafe(self._ws.transport.abort)
        self._thread.join(10.0)
        if not self._thread.is_alive():
            self._loop.close()


def wait_until(cond: Any, timeout: float = 30.0, period: float = 0.02) -> bool:
    """Poll ``cond()`` until true or ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(period)
    return bool(cond())


def connect(app: Any, **kw: Any) -> tuple[WsClient, Any]:
    """A headless client of a running ``TeleopApp`` and the server's view of it."""
    before = set(app.views)
    client = WsClient(app.port, **kw)
    assert wait_until(lambda: set(app.views) - before, timeout=60.0)
    (cid,) = set(app.views) - before
    return client, app.views[cid]


def uuid(handle: Any) -> str:
    """The id viser's messages use for a GUI handle."""
    return str(handle._impl.uuid)


class GuiWatcher(WsClient):
    """A headless viser client that keeps the text of every message it receives."""

    def __init__(self, port: int) -> None:
        self.texts: list[str] = []
        super().__init__(port, keep_files=True)

    def _keep_files(self, frame: bytes) -> None:
        self.texts.extend(repr(m) for m in decode_frame(frame))

    def seen(self, pattern: str) -> bool:
        """True if a message received so far matches the regular expression."""
        return any(re.search(pattern, t) for t in list(self.texts))


@contextlib.contextmanager
def served_app(recordings_dir: Path, **kw: Any) -> Iterator[Any]:
    """A ``TeleopApp`` on a free loopback port at 200 Hz, recording into
    ``recordings_dir``, served (display thread included) until the block ends."""
    from mmteleop_app.teleop import TeleopApp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    app = TeleopApp(host="127.0.0.1", port=port, rate=200.0, **kw)
    app.recordings_dir = recordings_dir
    th = threading.Thread(target=app.run_forever, daemon=True)
    th.start()
    try:
        yield app
    finally:
        app.close()
        th.join(timeout=5)
