"""The bench's headless viewers: a process of websocket clients speaking viser's protocol.

They need neither viser nor the app, only ``websockets`` and ``msgspec`` (viser's own
dependencies), so the library can start them; the served phase
(:mod:`mmteleop_app.served_bench`) does.
"""

from __future__ import annotations

import asyncio
import json
import sys
import threading
from collections.abc import Sequence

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


async def _viewers(port: int, n: int, version: str, counts: list[list[int]]) -> None:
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

    await asyncio.gather(*(one(i) for i in range(n)))


def viewer_main(argv: Sequence[str]) -> None:
    """Entry point of the viewer process: ``PORT N VERSION``; runs until stdin closes.

    Opens ``N`` headless websocket clients to viser on ``127.0.0.1:PORT``; each performs
    viser's handshake (subprotocol ``viser-v<VERSION>``, then a camera message, after
    which the server counts it as a client) and receives every scene update. Prints
    ``[[messages, bytes], ...]`` (per viewer, so far) as one JSON line for every line it
    reads on stdin, and once more at the end.
    """
    port, n, version = int(argv[0]), int(argv[1]), argv[2]
    counts = [[0, 0] for _ in range(n)]
    try:
        asyncio.run(_viewers(port, n, version, counts))
    finally:
        print(json.dumps(counts), flush=True)


VIEWER_CODE = (
    "import sys; from mmteleop.bench.viewers import viewer_main; viewer_main(sys.argv[1:])"
)
"""``python -c`` code of the viewer process (:func:`viewer_main`), as the served phase
(:mod:`mmteleop_app.served_bench`) starts it."""
