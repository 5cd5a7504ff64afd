"""Every use of viser's private API, each behind one small function.

viser 1.x offers no public way to do these things; keeping them here means a viser
upgrade that moves them breaks one module, and each function says what it falls back
to (or why it cannot).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable
from typing import Any

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

logger = logging.getLogger(__name__)


def joint_frames(viser_urdf: ViserUrdf, urdf: yourdfpy.URDF) -> dict[str, Any] | None:
    """Each URDF joint's frame in the scene (its child link, at the joint origin), by
    joint name, or None where ``ViserUrdf`` does not expose them as expected.

    Why private: ``ViserUrdf`` keeps the frame handles it poses in ``_joint_frames``
    (one per joint of ``urdf.joint_map``, in that order). The closed-form poser assigns
    them directly and the activation markers are attached to them, so that neither
    needs a full ``update_cfg`` per frame.
    """
    frames = getattr(viser_urdf, "_joint_frames", None)
    if frames is None or len(frames) != len(urdf.joint_map):
        return None
    return dict(zip(urdf.joint_map, frames, strict=True))


def urdf_scale(viser_urdf: ViserUrdf) -> float:
    """The scale ``ViserUrdf`` was built with (1.0 where it does not say).

    Why private: the closed-form poser only reproduces ``update_cfg`` at scale 1, and
    ``ViserUrdf`` stores its ``scale`` argument only as ``_scale``.
    """
    return float(getattr(viser_urdf, "_scale", 1.0))


def warm_icons(icons: Iterable[viser.IconName]) -> None:
    """Load ``icons`` into viser's per-name icon cache now.

    Why private: viser reads an icon's SVG from its icon archive on first use, in
    ``viser._icons.svg_from_icon``; there is no public way to do it ahead of time. A
    viser without this helper only loses the warm-up.
    """
    try:
        from viser._icons import svg_from_icon

        for icon in icons:
            svg_from_icon(icon)
    except Exception:  # pragma: no cover - a viser without this helper: no harm
        logger.debug("icon warm-up skipped", exc_info=True)


def force_transform_pose(
    gizmo: viser.TransformControlsHandle, position: np.ndarray, wxyz: np.ndarray
) -> None:
    """Put ``gizmo`` at ``(position, wxyz)`` and send it even if viser believes it is
    there already.

    Why private: a handle's setter sends nothing when the new value equals the stored
    one, but a client may have stored junk there (wrong length, strings) that the
    browser never showed. Invalidating the stored pose in ``gizmo._impl`` makes the
    public setters send.
    """
    impl = gizmo._impl
    impl.position = np.full(3, np.nan)
    impl.wxyz = np.full(4, np.nan)
    gizmo.position = np.asarray(position, dtype=float)
    gizmo.wxyz = np.asarray(wxyz, dtype=float)


def gui_uuid(handle: Any) -> str:
    """The DOM id viser gives a GUI input (its ``for=`` label target).

    Why private: the id is only in ``handle._impl.uuid``; the operator-token field needs
    it to be masked by a CSS rule (viser has no password input).
    """
    return str(handle._impl.uuid)


def set_uplot_data(handle: viser.GuiUplotHandle, data: tuple[np.ndarray, ...]) -> None:
    """Show ``data`` (x, then each series; 1-D arrays of one length) in ``handle``'s
    chart, in the arrays' own dtype (float32: half the bytes of float64).

    Why private: the public ``handle.data`` setter casts every array to float64; the
    browser's chart takes any typed array. Here the handle's stored props (what a
    browser that connects later is sent) and the update message carry ``data`` as
    given. A viser without ``_impl.props`` or ``_queue_update`` gets the public
    setter (float64).
    """
    arrays = tuple(np.ascontiguousarray(a) for a in data)
    try:
        props: Any = handle._impl.props
        props.data = arrays
        queue = handle._queue_update
    except AttributeError:  # pragma: no cover - another viser
        handle.data = arrays
        return
    queue("data", arrays)


ACK_KEY = "mmteleop-display-ack"
"""The ``localStorage`` key the display acknowledgements ask for (never written)."""


def gate_broadcast(server: viser.ViserServer,
                   wait: Callable[[int], Awaitable[None]]) -> bool:
    """Make each client's share of the shared (broadcast) stream ``await wait(id)``
    before it takes its next window of messages; False where this viser has no such
    stream (then nothing is gated).

    Why private: viser sends the shared scene and GUI to every client from one
    persistent buffer, through one window generator per connection
    (``_websock_server._broadcast_buffer.window_generator``), with no public way to
    pace one client. Wrapping that generator holds a slow client's next window back;
    meanwhile the buffer keeps only the newest message of each kind (viser's
    redundancy keys), so when the client catches up it gets the current state, not
    the backlog. Other clients are not affected.
    """
    buffer = getattr(getattr(server, "_websock_server", None), "_broadcast_buffer", None)
    original = getattr(buffer, "window_generator", None)
    if buffer is None or original is None:
        return False

    def window_generator(client_id: int, backlog_done_message: Any = None) -> Any:
        return _gated(original(client_id, backlog_done_message=backlog_done_message),
                      client_id, wait)

    buffer.window_generator = window_generator
    return True


async def _gated(windows: Any, client_id: int,
                 wait: Callable[[int], Awaitable[None]]) -> AsyncIterator[Any]:
    try:
        while True:
            await wait(client_id)
            try:
                window = await windows.__anext__()
            except StopAsyncIteration:
                return
            yield window
    finally:
        await windows.aclose()


def request_ack(client: viser.ClientHandle, request_uuid: str) -> None:
    """Ask ``client`` for :data:`ACK_KEY` from its ``localStorage``; a browser answers
    once it has handled every message sent before (its message queue is in order).

    Why private: viser's public ``client.local_storage.get_item`` blocks the caller
    until the answer arrives; this only queues the request
    (``client._websock_connection``), the answer goes to :func:`on_ack`.
    """
    from viser._messages import LocalStorageGetItemRequestMessage

    client._websock_connection.queue_message(
        LocalStorageGetItemRequestMessage(key=ACK_KEY, request_uuid=request_uuid))


def on_ack(server: viser.ViserServer, callback: Callable[[int, str], None]) -> bool:
    """Call ``callback(client_id, request_uuid)`` on viser's event loop for every
    ``localStorage`` answer a client sends; False where this viser cannot.

    Why private: the answers reach only the handlers registered on
    ``server._websock_server`` (the public API waits for one answer at a time).
    """
    try:
        from viser._messages import LocalStorageGetItemResponseMessage

        def handler(client_id: int, message: Any) -> None:
            callback(int(client_id), str(message.request_uuid))

        server._websock_server.register_handler(LocalStorageGetItemResponseMessage, handler)
    except (AttributeError, ImportError):  # pragma: no cover - another viser
        return False
    return True
