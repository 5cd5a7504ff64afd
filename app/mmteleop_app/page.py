"""The viser server of a page, with the look both pages share (theme, first camera)."""

from __future__ import annotations

import logging
import threading

import viser

from . import noise, number_boxes
from ._viser_private import (
    cap_incoming_frames,
    guard_gui_updates,
    make_client_thread_safe,
    make_server_thread_safe,
)
from .viser_hooks import TESTED_VISER, check_hooks

logger = logging.getLogger(__name__)

BRAND_RGB = (31, 119, 180)
"""The page's brand colour (the platform's blue)."""
HOME_CAMERA = ((0.35, -1.85, 1.15), (0.95, 0.25, 0.42))
"""The first camera view: position and look-at point [m], behind and left of the
robot's home, looking at the arm's workspace."""


def start_server(host: str, port: int, label: str) -> viser.ViserServer:
    """A viser server on ``host:port`` with the pages' theme and first camera view:
    behind and left of the robot's home, looking at the arm's workspace [m].

    The control panel is docked right (and the plots, see :mod:`.plots`, left), so the
    3D canvas is exactly the part of the page no panel covers: what the camera frames
    (:mod:`.camera`) is never hidden behind a panel, and each panel scrolls on its own.
    """
    server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    try:
        check_hooks(server, host)  # off loopback: no page without its guards
    except BaseException:
        server.stop()
        raise
    server.gui.configure_theme(
        control_width="large", show_share_button=False, brand_color=BRAND_RGB,
    )
    server.gui.main_panel.dock_right()
    number_boxes.install(server.gui)
    server.initial_camera.position = HOME_CAMERA[0]
    server.initial_camera.look_at = HOME_CAMERA[1]
    server.initial_camera.up = (0.0, 0.0, 1.0)
    guard_clients(server)
    return server


def guard_clients(server: viser.ViserServer) -> None:
    """What every page does against misbehaving clients and viser's cross-thread race
    (issue 11, W2 and W13; see :mod:`mmteleop_app.noise`): frames capped at
    :data:`~mmteleop_app.noise.MAX_FRAME_BYTES`, thread-safe message events, viser's
    warnings and handler failures as rate-limited one-line logs."""
    noise.install()
    _installed("make_server_thread_safe", make_server_thread_safe(server))
    _installed("guard_gui_updates", guard_gui_updates(
        server, lambda handle, exc: noise.refused_value(None, handle, exc)))

    # Async: viser awaits it on its event loop before any (sync) handler of the page
    # runs on the thread pool, so no control is built before the guards are on.
    @server.on_client_connect
    async def _(client: viser.ClientHandle) -> None:
        _installed("cap_incoming_frames",
                   cap_incoming_frames(server, client.client_id, noise.MAX_FRAME_BYTES))
        _installed("make_client_thread_safe", make_client_thread_safe(client))
        _installed("guard_gui_updates", guard_gui_updates(
            client, lambda handle, exc: noise.refused_value(client, handle, exc)))


_NOT_INSTALLED: set[str] = set()


def _installed(hook: str, ok: bool) -> None:
    """Say once per process, in one line, that a guard did not install (the start-up
    check, :func:`.viser_hooks.check_hooks`, found its names, so this is a surprise)."""
    if not ok and hook not in _NOT_INSTALLED:
        _NOT_INSTALLED.add(hook)
        logger.warning("viser guard %s did not install (is viser outside %s?)", hook,
                       TESTED_VISER)


def home_direction() -> tuple[float, float, float]:
    """The first view's direction from its look-at point to the camera (unnormalised)."""
    (px, py, pz), (lx, ly, lz) = HOME_CAMERA
    return (px - lx, py - ly, pz - lz)


def stop_display(stop: threading.Event, thread: threading.Thread | None,
                 timeout: float = 2.0) -> None:
    """Signal a page's display thread to end and wait for it (not if called from it)."""
    stop.set()
    if thread is not None and thread is not threading.current_thread():
        thread.join(timeout=timeout)
