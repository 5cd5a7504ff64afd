"""The bench's headless viewers: a process of websocket clients speaking viser's protocol.

They need neither viser nor the app, only ``websockets`` and ``msgspec`` (viser's own
dependencies), so the library can start them; the served phase
(:mod:`mmteleop_app.served_bench`) does.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import threading
from collections.abc import Sequence
from typing import Any

# --------------------------------------------------------------------- 6: served loop
#
# The phase itself (the app served, viewers connected, steps stamped) is
# app.served_bench.served_loop, imported only when it runs: this module imports neither
# viser nor the app. What stays here is the viewer process, which needs neither.


VIEWER_CAMERA_MESSAGE: dict[str, object] = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [-0.6, -2.1, 1.35],
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 720,
    "image_width": 1280,
    "look_at": [0.55, 0.05, 0.45],
    "up_direction": [0.0, 0.0, 1.0],
}
"""The first message a browser sends: viser counts a client once its camera arrives."""


KINDS = ("scene", "plots", "other")
"""What the viewers split their received bytes into: scene nodes (the robot, target,
trails), the charts (uPlot data and scales) and everything else (controls, status)."""


def decode_frame(frame: bytes, zstd: Any = None) -> dict[str, Any]:
    """The msgpack mapping of one viser websocket frame (``messages``,
    ``binaryBufferLengths``, ...): ``[8 B size][8 B zstd size][zstd msgpack]...``
    (viser 1.x); the binary buffers after it are not decoded.

    Args:
        frame: The frame's bytes.
        zstd: A ``zstandard.ZstdDecompressor`` to reuse (None: a new one).
    """
    import msgspec
    import zstandard

    size = int.from_bytes(frame[:8], "little")
    zsize = int.from_bytes(frame[8:16], "little")
    zstd = zstd or zstandard.ZstdDecompressor()
    return msgspec.msgpack.decode(zstd.decompress(frame[16:16 + zsize], max_output_size=size))


class WireSplit:
    """Splits viser's websocket frames into :data:`KINDS` and answers the server's
    ``localStorage`` requests (the display acknowledgements of
    :mod:`mmteleop_app.flow`), as a browser does.

    A frame is ``[8 B size][8 B zstd size][zstd msgpack][padding][binary buffers]``
    (viser 1.x). Its bytes are attributed to its messages: the compressed part in
    proportion to each message's msgpack size, every binary buffer to the message
    that refers to it.
    """

    def __init__(self) -> None:
        import zstandard

        self._zstd = zstandard.ZstdDecompressor()
        self._plots: set[str] = set()

    def split(self, frame: bytes) -> tuple[dict[str, int], list[dict[str, object]]]:
        """Bytes of ``frame`` per kind, and the requests to answer."""
        import msgspec

        inner = decode_frame(frame, self._zstd)
        messages = inner.get("messages", [])
        binary = list(inner.get("binaryBufferLengths", []) or [])
        weights = [len(msgspec.msgpack.encode(m)) for m in messages]
        head = len(frame) - sum(binary)
        total_w = max(1, sum(weights))
        out = dict.fromkeys(KINDS, 0)
        replies: list[dict[str, object]] = []
        for m, w in zip(messages, weights):
            kind = self._kind(m)
            out[kind] += head * w // total_w + sum(binary[i] for i in _binary_refs(m))
            if m.get("type") == "LocalStorageGetItemRequestMessage":
                replies.append({"type": "LocalStorageGetItemResponseMessage", "value": None,
                                "error": None, "request_uuid": m.get("request_uuid")})
        return out, replies

    def _kind(self, m: dict[str, object]) -> str:
        kind = m.get("type")
        if kind == "GuiUplotMessage":
            self._plots.add(str(m.get("uuid")))
            return "plots"
        if kind == "GuiUpdateMessage":
            return "plots" if m.get("uuid") in self._plots else "other"
        return "scene" if "name" in m else "other"


def _binary_refs(obj: object) -> list[int]:
    """Indices of the binary buffers ``obj`` refers to (viser's placeholders)."""
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            return [int(obj["__binary_index"])]
        return [i for v in obj.values() for i in _binary_refs(v)]
    if isinstance(obj, (list, tuple)):
        return [i for v in obj for i in _binary_refs(v)]
    return []


UPDATE_GAP_S = 0.01
"""Scene messages closer together than this [s] count as one update: viser may split
one display frame's flush into several websocket messages."""
SLOW_READ_S = 0.25
"""A slow viewer (issue 17, item 4) sleeps this long [s] after each message it reads."""


async def _viewers(port: int, n: int, version: str, counts: list[list[int]],
                   slow: int = 0) -> None:
    import msgspec
    import websockets

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()

    def read_commands() -> None:  # a line: print the counts so far; EOF: stop
        for _ in sys.stdin:
            print(json.dumps(counts), flush=True)
        loop.call_soon_threadsafe(stop.set)

    threading.Thread(target=read_commands, daemon=True).start()

    async def one(i: int) -> None:
        wire = WireSplit()
        last_update = -1.0
        async with websockets.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{version}"],  # type: ignore[list-item]
            max_size=None, open_timeout=20,
        ) as ws:
            await ws.send(msgspec.msgpack.encode(VIEWER_CAMERA_MESSAGE))
            while not stop.is_set():
                try:
                    msg = await asyncio.wait_for(ws.recv(), 0.1)
                except asyncio.TimeoutError:
                    continue
                counts[i][0] += 1
                counts[i][1] += len(msg)
                kinds, replies = wire.split(msg if isinstance(msg, bytes) else msg.encode())
                for k, kind in enumerate(KINDS):
                    counts[i][2 + k] += kinds[kind]
                if kinds["scene"] and (now := loop.time()) - last_update >= UPDATE_GAP_S:
                    counts[i][2 + len(KINDS)] += 1  # a new scene update (not its 2nd part)
                    last_update = now
                for reply in replies:
                    await ws.send(msgspec.msgpack.encode(reply))
                if i < slow:
                    await asyncio.sleep(SLOW_READ_S)

    await asyncio.gather(*(one(i) for i in range(n)))


def viewer_main(argv: Sequence[str]) -> None:
    """Entry point of the viewer process: ``PORT N VERSION [SLOW]``; runs until stdin
    closes.

    Opens ``N`` headless websocket clients to viser on ``127.0.0.1:PORT``; each performs
    viser's handshake (subprotocol ``viser-v<VERSION>``, then a camera message, after
    which the server counts it as a client) and receives every scene update. Prints
    ``[[messages, bytes, scene, plots, other, scene updates], ...]`` (per viewer, so
    far; the middle three are bytes per :data:`KINDS`, the last the messages that
    carried a scene update, at most one per :data:`UPDATE_GAP_S`) as one JSON line for
    every line it reads on stdin, and once more at the end. Each answers the server's
    ``localStorage`` requests as a browser does (:class:`WireSplit`). The first ``SLOW``
    viewers (default 0) read slowly: :data:`SLOW_READ_S` of sleep after each message.
    """
    port, n, version = int(argv[0]), int(argv[1]), argv[2]
    slow = int(argv[3]) if len(argv) > 3 else 0
    counts = [[0, 0] + [0] * len(KINDS) + [0] for _ in range(n)]
    try:
        asyncio.run(_viewers(port, n, version, counts, slow))
    finally:
        print(json.dumps(counts), flush=True)


VIEWER_CODE = (
    "import sys; from mmteleop.bench.viewers import viewer_main; viewer_main(sys.argv[1:])"
)
"""``python -c`` code of the viewer process (:func:`viewer_main`), as the served phase
(:mod:`mmteleop_app.served_bench`) starts it."""


# ------------------------------------------------------------ the operator's gizmo drag

DRAG_GIZMO = "/target_gizmo"
"""The scene name of the operator's target gizmo (``mmteleop_app.controls.target``)."""


async def _drag(port: int, version: str, hz: float) -> None:
    import msgspec
    import websockets

    loop = asyncio.get_running_loop()
    commands: asyncio.Queue[str] = asyncio.Queue()

    def read_commands() -> None:  # "drag SECONDS OWNER X Y Z R" per phase; EOF: stop
        for line in sys.stdin:
            loop.call_soon_threadsafe(commands.put_nowait, line)
        loop.call_soon_threadsafe(commands.put_nowait, "")

    threading.Thread(target=read_commands, daemon=True).start()
    async with websockets.connect(
        f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{version}"],  # type: ignore[list-item]
        max_size=None, open_timeout=20,
    ) as ws:
        await ws.send(msgspec.msgpack.encode(VIEWER_CAMERA_MESSAGE))

        async def drain() -> None:  # read everything, answer as a browser does
            wire = WireSplit()
            async for msg in ws:
                _, replies = wire.split(msg if isinstance(msg, bytes) else msg.encode())
                for reply in replies:
                    await ws.send(msgspec.msgpack.encode(reply))

        reader = asyncio.ensure_future(drain())
        print(json.dumps({"connected": True}), flush=True)
        while line := await commands.get():
            _, seconds, owner, *xyzr = line.split()
            x, y, z, r = map(float, xyzr)
            base = {"name": DRAG_GIZMO, "owner": owner}
            await ws.send(msgspec.msgpack.encode({"type": "TransformControlsDragStartMessage",
                                                  **base}))
            start, sent, late = loop.time(), 0, 0.0
            while (t := sent / hz) < float(seconds):
                late = max(late, loop.time() - (start + t))
                a = 2 * math.pi * t / 4.0  # once round in 4 s
                pose = {"wxyz": [1.0, 0.0, 0.0, 0.0],
                        "position": [x + r * math.cos(a), y + r * math.sin(a), z]}
                await ws.send(msgspec.msgpack.encode(
                    {"type": "TransformControlsUpdateMessage", **base, **pose}))
                sent += 1
                await asyncio.sleep(max(0.0, start + sent / hz - loop.time()))
            await ws.send(msgspec.msgpack.encode({"type": "TransformControlsDragEndMessage",
                                                  **base}))
            print(json.dumps({"sent": sent, "late_max_s": late}), flush=True)
        reader.cancel()


def dragger_main(argv: Sequence[str]) -> None:
    """Entry point of the dragging operator: ``PORT VERSION HZ``; runs until stdin closes.

    One websocket client that drags the target gizmo as a browser does: for every line
    ``drag SECONDS OWNER X Y Z R`` on stdin it sends a drag start, then ``HZ`` pose
    updates a second for ``SECONDS`` (a circle of radius ``R`` [m] about ``X Y Z``,
    ``OWNER`` the client id the server gave it), then a drag end, and prints one JSON
    line: the updates sent and how late the latest was. Meanwhile it reads whatever the
    server sends and answers its ``localStorage`` requests (:class:`WireSplit`).
    """
    asyncio.run(_drag(int(argv[0]), argv[1], float(argv[2])))


DRAGGER_CODE = (
    "import sys; from mmteleop.bench.viewers import dragger_main; dragger_main(sys.argv[1:])"
)
"""``python -c`` code of the dragging operator (:func:`dragger_main`)."""
