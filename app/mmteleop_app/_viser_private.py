"""Every use of viser's private API, each behind one small function.

viser 1.x offers no public way to do these things; keeping them here means a viser
upgrade that moves them breaks one module, and each function says what it falls back
to (or why it cannot).
"""

from __future__ import annotations

import contextlib
import logging
import ssl
import threading
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Iterator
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


def urdf_meshes(viser_urdf: ViserUrdf) -> list[Any]:
    """The mesh handles ``ViserUrdf`` added for the robot's visual (and collision)
    geometry, or ``[]`` where it does not expose them as expected.

    Why private: ``ViserUrdf`` keeps them in ``_meshes`` and offers no way to set their
    material's properties (side, shadows) beyond one colour. The ghost robots are drawn
    by their back faces only, without shadows (:mod:`.ghost_scene`); with ``[]`` they
    keep viser's look (both the ghost and the robot still drawn, the ghost over it).
    """
    meshes = getattr(viser_urdf, "_meshes", None)
    if not isinstance(meshes, list):
        return []
    return [m for m in meshes if isinstance(m, viser.MeshHandle)]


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


def gui_uuid(handle: Any) -> str:
    """The DOM id viser gives a GUI input (its ``for=`` label target).

    Why private: the id is only in ``handle._impl.uuid``; the operator-token field needs
    it to be masked by a CSS rule (viser has no password input).
    """
    return str(handle._impl.uuid)


def _live_connection(server: viser.ViserServer, client_id: int) -> Any:
    """viser's live ``websockets`` connection of ``client_id`` (None if gone).

    Raises:
        AttributeError: a viser that keeps its connections elsewhere.
    """
    return server._websock_server._live_connections.get(client_id)  # type: ignore[attr-defined]


def remote_address(server: viser.ViserServer, client_id: int) -> str | None:
    """The remote IP address of client ``client_id``'s websocket, or None if unknown.

    Why private: viser keeps each live ``websockets`` connection in
    ``_websock_server._live_connections`` and does not expose its ``remote_address``.
    The operator-token back-off counts wrong tries per source with it (issue 11, W1);
    None (a viser without it, or a client already gone) only loses the per-source count.
    """
    try:
        conn = _live_connection(server, client_id)
        addr = None if conn is None else conn.remote_address
    except Exception:  # pragma: no cover - a viser without these attributes
        return None
    if isinstance(addr, tuple) and addr and isinstance(addr[0], str):
        return addr[0]
    return None


def transfer_pending(client: viser.ClientHandle, transfer_uuid: str) -> bool | None:
    """True while a part of download ``transfer_uuid`` waits in ``client``'s queue (viser
    has not yet taken it for sending); None if the client is gone (or this viser keeps
    its queue elsewhere).

    Why private: viser's per-client ``AsyncMessageBuffer`` (``message_from_id`` under
    ``buffer_lock``; ``done`` once the connection closed) is not exposed. The paced
    downloads queue one part at a time and wait for it to leave (issue 11, W3); without
    this a transfer cannot be paced and is abandoned.
    """
    try:
        buffer = client._websock_connection.get_message_buffer()  # type: ignore[attr-defined]
        if buffer.done:
            return None
        with buffer.buffer_lock:
            queued = list(buffer.message_from_id.values())
    except Exception:  # pragma: no cover - a viser without these attributes
        return None
    return any(getattr(m, "transfer_uuid", None) == transfer_uuid for m in queued)


def queue_file_start(client: viser.ClientHandle, transfer_uuid: str, filename: str,
                     mime_type: str, part_count: int, size_bytes: int) -> None:
    """Announce a file download of ``part_count`` parts to ``client``.

    Why private: ``ClientHandle.send_file_download`` takes the whole content as one
    ``bytes`` and queues every part at once; streaming a file part by part needs its two
    messages (``FileTransferStartDownload``, ``FileTransferPart``) queued one by one.
    """
    from viser import _messages

    client._websock_connection.queue_message(  # type: ignore[attr-defined]
        _messages.FileTransferStartDownload(
            save_immediately=True, transfer_uuid=transfer_uuid, filename=filename,
            mime_type=mime_type, part_count=part_count, size_bytes=size_bytes))
    client.flush()


def queue_file_part(client: viser.ClientHandle, transfer_uuid: str, index: int,
                    content: bytes) -> None:
    """Send part ``index`` of a download announced by :func:`queue_file_start`."""
    from viser import _messages

    client._websock_connection.queue_message(  # type: ignore[attr-defined]
        _messages.FileTransferPart(None, transfer_uuid=transfer_uuid, part_index=index,
                                   content=content))
    client.flush()


def cap_incoming_frames(server: viser.ViserServer, client_id: int, max_bytes: int) -> bool:
    """Make ``client_id``'s websocket refuse frames above ``max_bytes`` (the connection
    is closed with 1009 *message too big* before such a frame is decoded); True if set.

    Why private: viser serves every connection with ``max_size=50 MiB`` and offers no
    option; the ``websockets`` protocol object of a live connection
    (``_websock_server._live_connections``) keeps its limit in ``max_size``. A 9-MB
    mistyped gizmo pose was decoded into a million Python floats and echoed whole into a
    warning (issue 11, W2).
    """
    try:
        conn = _live_connection(server, client_id)
        if conn is None:
            return False
        protocol = conn.protocol
        # websockets >= 13 reads max_message_size for every frame it parses.
        attr = next((a for a in ("max_message_size", "max_size") if hasattr(protocol, a)), None)
        if attr is None:  # pragma: no cover - a websockets that keeps it elsewhere
            return False
        setattr(protocol, attr, int(max_bytes))
    except Exception:  # pragma: no cover - a viser or websockets without these
        return False
    return True


def _wake_waiters(event: Any) -> None:
    """What ``asyncio.Event.set`` does, on the event's own loop thread."""
    event._mmteleop_pending = False  # a set() from now on schedules its own wake-up
    event._value = True
    for fut in list(event._waiters):
        if not fut.done():
            fut.set_result(True)


class _ThreadSafeEvent:
    """Mixin whose ``set`` from a foreign thread hands the wake-up to the event's loop."""

    def set(self) -> None:
        loop = getattr(self, "_mmteleop_loop", None) or getattr(self, "_loop", None)
        if loop is None or getattr(loop, "_thread_id", None) == threading.get_ident():
            super().set()  # type: ignore[misc]
            return
        self._value = True  # type: ignore[attr-defined]  # read at once by is_set()
        if getattr(self, "_mmteleop_pending", False):
            return  # the wake-up on its way wakes every waiter there is when it runs
        self._mmteleop_pending = True  # one loop wake-up (a syscall) per burst (issue 24)
        try:
            loop.call_soon_threadsafe(_wake_waiters, self)
        except RuntimeError:  # loop closed: nobody left to wake
            self._mmteleop_pending = False


_SAFE_EVENT_CLASSES: dict[type, type] = {}


def make_buffer_thread_safe(buffer: Any) -> bool:
    """Make ``buffer.message_event.set()`` safe from any thread; True if done.

    Why private: viser's ``AsyncMessageBuffer.push`` calls ``asyncio.Event.set()`` on
    ``message_event`` from whatever thread queues a message; ``Event.set`` iterates the
    waiters' deque that the event loop mutates concurrently, which raised ``RuntimeError:
    deque mutated during iteration`` under load and lost that display frame or a
    browser's controls (issue 11, W13). The event's class is switched in place (it may
    already be awaited) to one whose foreign-thread ``set`` marks it set and wakes the
    waiters on the loop via ``call_soon_threadsafe``.
    """
    event = getattr(buffer, "message_event", None)
    if event is None or not hasattr(event, "_waiters") or not hasattr(event, "_value"):
        return False
    cls = type(event)
    if issubclass(cls, _ThreadSafeEvent):
        return True
    safe = _SAFE_EVENT_CLASSES.get(cls)
    if safe is None:
        safe = _SAFE_EVENT_CLASSES[cls] = type(f"ThreadSafe{cls.__name__}",
                                               (_ThreadSafeEvent, cls), {})
    try:
        event._mmteleop_loop = getattr(buffer, "event_loop", None)
        event.__class__ = safe
    except TypeError:  # pragma: no cover - an Event implemented in C
        return False
    return True


def make_server_thread_safe(server: viser.ViserServer) -> bool:
    """:func:`make_buffer_thread_safe` for the broadcast buffer of ``server``."""
    try:
        buffer = server._websock_server._broadcast_buffer  # type: ignore[attr-defined]
    except AttributeError:  # pragma: no cover
        return False
    return make_buffer_thread_safe(buffer)


def make_client_thread_safe(client: viser.ClientHandle) -> bool:
    """:func:`make_buffer_thread_safe` for ``client``'s own buffer."""
    try:
        buffer = client._websock_connection.get_message_buffer()  # type: ignore[attr-defined]
    except AttributeError:  # pragma: no cover
        return False
    return make_buffer_thread_safe(buffer)


def set_uplot_data(handle: viser.GuiUplotHandle, data: tuple[np.ndarray, ...],
                   series: tuple[viser.uplot.Series, ...] | None = None,
                   scales: dict[str, viser.uplot.Scale] | None = None) -> None:
    """Show ``data`` (x, then each series; 1-D arrays of one length) in ``handle``'s
    chart, in the arrays' own dtype (float32: half the bytes of float64), with
    ``series`` (one per array) and ``scales`` where given, all in one message.

    One message, because apart they break the browser's chart (both seen in Chromium
    on viser 1.1.1):

    - a browser can get new series before data with as many arrays (a slow client's
      share of the broadcast is held back, and a newer data message replaces an
      older one at the end of the queue): uPlot reads a missing array, throws
      (``Cannot read properties of undefined (reading 'length')``), and the chart
      never draws again, although its legend lists the new series;
    - (with the scales) see :meth:`mmteleop_app.plots.PlotPanel.update`.

    Why private: the public ``handle.data`` setter casts every array to float64, and
    each public setter sends a message of its own; the browser's chart takes any
    typed array. Here the handle's stored props (what a browser that connects later
    is sent) and the one update message carry the values as given. A viser without
    ``_impl.props`` or ``_queue_update`` gets the public setters (float64).
    """
    from viser._messages import GuiUpdateMessage

    arrays = tuple(np.ascontiguousarray(a) for a in data)
    if series is not None and len(series) != len(arrays):
        raise ValueError(f"{len(series)} series for {len(arrays)} data arrays")
    try:
        props: Any = handle._impl.props
        uuid = handle._impl.uuid
        send = handle._impl.gui_api._websock_interface.queue_message
    except AttributeError:  # pragma: no cover - another viser
        if series is not None and len(series) < len(handle.series):
            handle.series = series
        handle.data = arrays
        if series is not None:
            handle.series = series
        if scales is not None:
            handle.scales = scales
        return
    updates: dict[str, Any] = {"data": arrays}
    if series is not None:
        props.series = series
        updates["series"] = series
    if scales is not None:
        props.scales = scales
        updates["scales"] = scales
    props.data = arrays
    send(GuiUpdateMessage(uuid, updates))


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


def guard_gui_updates(owner: viser.ViserServer | viser.ClientHandle,
                      on_error: Callable[[Any, Exception], None]) -> bool:
    """Catch what viser's handler of GUI updates raises for ``owner``'s GUI (a client's
    own, or the server's shared one) and hand it to ``on_error(handle, exc)`` (``handle``
    the input the message named, or None) instead of letting it become an unretrieved
    task's traceback (issue 26, H1). Returns False where viser keeps its handlers
    elsewhere (then nothing is guarded).

    Why private: viser casts a browser's value to the input's type (``float("abc")``)
    inside its own message handler, before any ``on_update`` callback runs, and offers
    no hook for a failed cast; the handler is swapped in the connection's (or server's)
    table of incoming handlers for a wrapper.
    """
    from viser._messages import GuiUpdateMessage

    try:
        gui = owner.gui
        original = gui._handle_gui_updates  # type: ignore[attr-defined]
        table = (owner._websock_connection if isinstance(owner, viser.ClientHandle)  # type: ignore[attr-defined]
                 else owner._websock_server)._incoming_handlers  # type: ignore[attr-defined]
        handlers = table[GuiUpdateMessage]
    except (AttributeError, KeyError):  # pragma: no cover - another viser
        return False

    async def guarded(client_id: int, message: Any) -> None:
        try:
            await original(client_id, message)  # type: ignore[arg-type]
        except Exception as exc:  # noqa: BLE001 - every failure is reported, none raised
            handles = gui._gui_input_handle_from_uuid  # type: ignore[attr-defined]
            on_error(handles.get(str(getattr(message, "uuid", ""))), exc)

    for i, cb in enumerate(handlers):
        if cb == original:
            handlers[i] = guarded
            return True
    return False  # pragma: no cover - not registered: nothing to guard


def resend_gui_value(client: viser.ClientHandle, handle: Any) -> None:
    """Send ``handle``'s current value to ``client`` even though viser believes the
    browser shows it (the browser shows what it sent, which viser refused).

    Why private: a handle's setter sends nothing when the value is unchanged; the update
    message is queued on the client's connection directly.
    """
    from viser._messages import GuiUpdateMessage

    impl = handle._impl
    client._websock_connection.queue_message(  # type: ignore[attr-defined]
        GuiUpdateMessage(impl.uuid, {"value": impl.value}))


@contextlib.contextmanager
def serving_tls(context: ssl.SSLContext) -> Iterator[list[bool]]:
    """While the block runs, viser's server starts with TLS: ``ssl=context`` added to
    its ``websockets.asyncio.server.serve`` call (``serve --tls-cert/--tls-key``). The
    list it yields gets one entry per call taken: empty after the block, the hook did
    not install (a viser that serves otherwise) and the server is plain HTTP.

    Why private: viser 1.1.1 has no TLS option; ``viser.infra.WebsockServer`` calls
    ``websockets.asyncio.server.serve`` (by that module path) on its thread while
    ``ViserServer()`` waits for it to listen, so wrapping that name around the
    construction reaches exactly that call. The HTTP page and the websocket share it.
    """
    import websockets.asyncio.server as ws_server

    original, taken = ws_server.serve, []

    def serve(*args: Any, **kwargs: Any) -> Any:
        kwargs.setdefault("ssl", context)
        taken.append(kwargs["ssl"] is context)
        return original(*args, **kwargs)

    with _TLS_LOCK:
        ws_server.serve = serve  # type: ignore[misc, assignment]
        try:
            yield taken
        finally:
            ws_server.serve = original  # type: ignore[misc]


_TLS_LOCK = threading.Lock()
