"""The viser server of a page, with the look both pages share (theme, first camera)."""

from __future__ import annotations

import threading

import viser

from . import noise
from ._viser_private import cap_incoming_frames, make_client_thread_safe, make_server_thread_safe

BRAND_RGB = (31, 119, 180)
"""The page's brand colour (the platform's blue)."""


def start_server(host: str, port: int, label: str) -> viser.ViserServer:
    """A viser server on ``host:port`` with the pages' theme and first camera view:
    behind and left of the robot's home, looking at the arm's workspace [m]."""
    server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    server.gui.configure_theme(
        control_width="large", show_share_button=False, brand_color=BRAND_RGB,
    )
    server.initial_camera.position = (0.35, -1.85, 1.15)
    server.initial_camera.look_at = (0.95, 0.25, 0.42)
    server.initial_camera.up = (0.0, 0.0, 1.0)
    guard_clients(server)
    return server


def guard_clients(server: viser.ViserServer) -> None:
    """What every page does against misbehaving clients and viser's cross-thread race
    (issue 11, W2 and W13; see :mod:`mmteleop_app.noise`): frames capped at
    :data:`~mmteleop_app.noise.MAX_FRAME_BYTES`, thread-safe message events, viser's
    warnings and handler failures as rate-limited one-line logs."""
    noise.install()
    make_server_thread_safe(server)

    # Async: viser awaits it on its event loop before any (sync) handler of the page
    # runs on the thread pool, so no control is built before the guards are on.
    @server.on_client_connect
    async def _(client: viser.ClientHandle) -> None:
        cap_incoming_frames(server, client.client_id, noise.MAX_FRAME_BYTES)
        make_client_thread_safe(client)


def stop_display(stop: threading.Event, thread: threading.Thread | None,
                 timeout: float = 2.0) -> None:
    """Signal a page's display thread to end and wait for it (not if called from it)."""
    stop.set()
    if thread is not None and thread is not threading.current_thread():
        thread.join(timeout=timeout)
