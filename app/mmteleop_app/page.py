"""The viser server of a page, with the look both pages share (theme, first camera)."""

from __future__ import annotations

import logging
import ssl
import threading
from pathlib import Path

import viser

from mmteleop.exceptions import UsageError

from . import noise, number_boxes
from ._viser_fanout import share_broadcast_frames
from ._viser_private import (
    cap_incoming_frames,
    guard_gui_updates,
    make_client_thread_safe,
    make_server_thread_safe,
    serving_tls,
)
from .viser_hooks import TESTED_VISER, check_hooks

logger = logging.getLogger(__name__)

BRAND_RGB = (31, 119, 180)
"""The page's brand colour (the platform's blue)."""
HOME_CAMERA = ((0.35, -1.85, 1.15), (0.95, 0.25, 0.42))
"""The first camera view: position and look-at point [m], behind and left of the
robot's home, looking at the arm's workspace."""


CONTROL_PANEL_PX = 384
"""Width of the control panel docked right [CSS px] (viser's ``control_width="large"``:
24 em of 16 px)."""
LAYOUT_CSS = (
    # The charts' legends: uPlot shows "--" for every value while no point is under the
    # cursor, which reads as missing data; the values (and their colons) show only
    # while the cursor is on the plot area, the names and colours always.
    ".uplot:not(:has(.u-over:hover)) .u-legend .u-value{display:none}"
    ".uplot:not(:has(.u-over:hover)) .u-legend th::after{content:none}"
    # The toasts sit at the top left of the 3D view (viser: right of the plots); they
    # stop short of the control panel docked right, so that a narrow window (1024 px)
    # keeps the controls readable under a toast. Not on a phone's layout (viser's
    # breakpoint: 36 em), which docks nothing right.
    "@media (min-width:36.01em){.mantine-Notifications-root{width:auto!important;"
    f"right:{CONTROL_PANEL_PX + 16}px!important}}}}"
    # The label of the slider with marks (ε, which names the robot's sections: "ε (0 =
    # platform · 0.5 = torso · 1 = arm)") gets 8.5 em instead of viser's 6.6: two lines,
    # not three.
    ".mantine-Flex-root:has(> div > .mantine-Flex-root > .mantine-Slider-root "
    ".mantine-Slider-markLabel) > div:first-child{width:8.5em!important}"
    # The boxes of a vector (Target [m], Roll, pitch, yaw): less padding than viser's
    # (0.5 em left, 1.75 em right for 0.83-em arrows) and a slightly smaller font, so
    # that the widest value a box shows ("-24.999") fits in any font, also when the
    # panel's scroll bar takes its width (TIAGo's page at 1280 x 720).
    ".mantine-NumberInput-root:has(+ .mantine-NumberInput-root) input,"
    ".mantine-NumberInput-root + .mantine-NumberInput-root input"
    "{padding-left:0.25em!important;padding-right:1.1em!important;font-size:0.9em!important}"
)
"""The pages' own layout rules (issue 25, item 10), installed by :func:`start_server`."""


def tls_context(cert: Path | str, key: Path | str) -> ssl.SSLContext:
    """The server's TLS context from a PEM certificate (chain) and its private key
    (``serve --tls-cert FILE --tls-key FILE``).

    Raises:
        UsageError: a file is missing, unreadable, not PEM, or the key does not match
            the certificate (one line).
    """
    for what, path in (("--tls-cert", cert), ("--tls-key", key)):
        if not Path(path).is_file():
            raise UsageError(f"{what} {path}: no such file")
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(str(cert), str(key))
    except ssl.SSLError as exc:
        raise UsageError(f"--tls-cert {cert} / --tls-key {key}: not a PEM certificate "
                         f"and its matching private key ({exc.reason or exc})") from None
    except OSError as exc:
        raise UsageError(f"--tls-cert {cert} / --tls-key {key}: {exc.strerror}") from None
    return context


def start_server(host: str, port: int, label: str,
                 tls: ssl.SSLContext | None = None) -> viser.ViserServer:
    """A viser server on ``host:port`` with the pages' theme and first camera view:
    behind and left of the robot's home, looking at the arm's workspace [m]; with
    ``tls``, served over https (and wss) only.

    The control panel is docked right (and the plots, see :mod:`.plots`, left), so the
    3D canvas is exactly the part of the page no panel covers: what the camera frames
    (:mod:`.camera`) is never hidden behind a panel, and each panel scrolls on its own.

    Raises:
        UsageError: ``tls`` is given but this viser did not take it (never plain HTTP
            when https was asked for).
    """
    if tls is None:
        server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    else:
        with serving_tls(tls) as taken:
            server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
        if not (taken and all(taken)):
            server.stop()
            raise UsageError(f"this viser ({getattr(viser, '__version__', '?')}) did not "
                             f"take the TLS hook (serving_tls); the tested viser is "
                             f"{TESTED_VISER}: refusing to serve plain HTTP")
    try:
        check_hooks(server, host)  # off loopback: no page without its guards
    except BaseException:
        server.stop()
        raise
    server.gui.configure_theme(
        control_width="large", show_share_button=False, brand_color=BRAND_RGB,
    )
    server.gui.main_panel.dock_right()
    # The docked region's width, stated: viser sizes a docked region from the theme's
    # control_width only if the theme reaches the browser before the placement, and
    # a late joiner's replay does not keep that order (measured: 320 px instead of
    # 384 in some page loads, which clipped TIAGo's target boxes; issue 25).
    server.gui.main_panel.set_width(CONTROL_PANEL_PX)
    number_boxes.install(server.gui)
    server.gui.add_html(f"<style>{LAYOUT_CSS}</style>", order=1e6)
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
    # Not a guard: each broadcast window encoded once for all viewers (issue 24).
    _installed("share_broadcast_frames", share_broadcast_frames(server))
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
