"""viser's private API for what each viewer costs the page (issue 24, item 3): one
encoding of each broadcast window for every viewer that takes it, and a browser's own
boxes and gizmo set without viser's echo and comparisons.

viser 1.1.1 sends the shared scene and GUI to every client from one persistent buffer,
but each connection's producer (``viser.infra._infra._message_producer``) turns the
window it takes into wire bytes on its own: every message's serialisable dict, the
msgpack of the window, its zstd compression. With 50 viewers the same display frame
is encoded 50 times. Here the broadcast buffer's producer looks the window up first:
viewers that are up to date take the same messages (the same objects, in the same
order) after each display frame, and get the same bytes, encoded once. A window that
differs (a late joiner's replay, a held-back viewer's catch-up, a message excluded for
one client) misses and is encoded as viser would. Each client's own buffer (its camera,
its controls) is never shared.

Why private: viser has no hook between taking a window and sending it; its
``ws_handler`` looks up the module's ``_message_producer`` each time a client connects,
so replacing that name reaches every later connection. Where viser differs (the name,
its signature or the aligned-buffer helper missing) nothing is replaced and every
client gets the stock path (``viser_hooks`` says so at start).
"""

from __future__ import annotations

import inspect
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import numpy as np
import viser

MAX_ENTRIES = 8
"""Windows kept for reuse (the newest; a display frame is one or two windows)."""
MAX_AGE_S = 0.25
"""A window's bytes are reused for at most this long [s] after they were encoded: its
``timestampSec`` (the browser paces frames by it) stays within this of the send."""
_PARAMS = ["websocket", "buffer", "client_id", "backlog_done_message"]
"""The signature of viser's producer that the replacement keeps."""
_STOCK: dict[str, Any] = {}
"""viser's own producer, once replaced (``"producer"``)."""


class FrameCache:
    """The encoded windows of one broadcast buffer (used on viser's event loop only).

    Attributes:
        encoded: Windows encoded so far.
        shared: Windows sent from the cache (encoded once for another client) so far.
    """

    def __init__(self) -> None:
        import zstandard

        self._zstd = zstandard.ZstdCompressor(level=1)  # as viser's producer
        self._entries: OrderedDict[tuple[int, ...],
                                   tuple[tuple[Any, ...], float, bytes]] = OrderedDict()
        self.encoded = 0
        self.shared = 0

    def frame(self, outgoing: Sequence[Any]) -> bytes:
        """The wire bytes of the window ``outgoing`` (viser messages), encoded once
        for every client that takes the same messages within :data:`MAX_AGE_S`."""
        messages = tuple(outgoing)
        key = tuple(map(id, messages))
        now = time.monotonic()
        hit = self._entries.get(key)
        # The entry holds the messages themselves, so their ids cannot be reused.
        if hit is not None and now - hit[1] <= MAX_AGE_S and all(
                a is b for a, b in zip(hit[0], messages, strict=True)):
            self.shared += 1
            return hit[2]
        data = encode_window(messages, self._zstd)
        self.encoded += 1
        self._entries[key] = (messages, now, data)
        self._entries.move_to_end(key)
        while len(self._entries) > MAX_ENTRIES:
            self._entries.popitem(last=False)
        return data


def encode_window(outgoing: Sequence[Any], zstd: Any) -> bytes:
    """viser's wire bytes of one window of messages (``_message_producer``'s encoding):
    ``[8 B msgpack size][8 B zstd size][zstd msgpack][padding][binary buffers]``
    (``zstd``: a ``zstandard.ZstdCompressor``, used by one thread at a time)."""
    import msgspec
    from viser.infra import _infra

    binary_buffers: list[memoryview] = []
    serialized = tuple(m.as_serializable_dict(binary_buffers) for m in outgoing)
    inner = msgspec.msgpack.encode({
        "messages": serialized,
        "timestampSec": time.perf_counter(),
        "binaryBufferLengths": tuple(b.nbytes for b in binary_buffers),
    })
    packed = zstd.compress(inner)
    parts: list[bytes | memoryview] = [len(inner).to_bytes(8, "little"),
                                       len(packed).to_bytes(8, "little"), packed]
    _infra._append_aligned_buffers(parts, binary_buffers, 16 + len(packed))
    return b"".join(parts)


def _stock_producer() -> Any:
    """viser's ``_message_producer`` if it has the expected shape, else None."""
    from viser.infra import _infra

    producer = _STOCK.get("producer", getattr(_infra, "_message_producer", None))
    if producer is None or not callable(getattr(_infra, "_append_aligned_buffers", None)):
        return None
    try:
        params = list(inspect.signature(producer).parameters)
    except (TypeError, ValueError):  # pragma: no cover - not a Python function
        return None
    return producer if params == _PARAMS else None


def frames_available(server: viser.ViserServer) -> bool:
    """True if :func:`share_broadcast_frames` can install on ``server``'s viser."""
    buffer = getattr(getattr(server, "_websock_server", None), "_broadcast_buffer", None)
    return buffer is not None and hasattr(buffer, "window_generator") and (
        _stock_producer() is not None)


def share_broadcast_frames(server: viser.ViserServer) -> bool:
    """Encode each window of ``server``'s broadcast buffer once for all the clients
    that take it (install before clients connect); False where this viser differs
    (then nothing changes). Idempotent."""
    if not frames_available(server):
        return False
    from viser.infra import _infra

    stock = _stock_producer()
    _STOCK.setdefault("producer", stock)
    if _infra._message_producer is not _shared_producer:
        _infra._message_producer = _shared_producer  # type: ignore[assignment]
    buffer = server._websock_server._broadcast_buffer  # type: ignore[attr-defined]
    if not isinstance(getattr(buffer, "_mmteleop_frames", None), FrameCache):
        buffer._mmteleop_frames = FrameCache()  # type: ignore[attr-defined]
    return True


def broadcast_frames(server: viser.ViserServer) -> FrameCache | None:
    """The frame cache of ``server``'s broadcast buffer (None: not installed)."""
    buffer = getattr(getattr(server, "_websock_server", None), "_broadcast_buffer", None)
    cache = getattr(buffer, "_mmteleop_frames", None)
    return cache if isinstance(cache, FrameCache) else None


async def _shared_producer(websocket: Any, buffer: Any, client_id: int,
                           backlog_done_message: Any = None) -> None:
    """viser's producer loop (take a window, send its bytes), the bytes of a broadcast
    buffer's windows from its :class:`FrameCache`; any other buffer: viser's own."""
    cache = getattr(buffer, "_mmteleop_frames", None)
    if not isinstance(cache, FrameCache):
        await _STOCK["producer"](websocket, buffer, client_id, backlog_done_message)
        return
    windows = buffer.window_generator(client_id, backlog_done_message=backlog_done_message)
    try:
        while not buffer.done:
            try:
                outgoing = await windows.__anext__()
            except StopAsyncIteration:
                break
            await websocket.send(cache.frame(outgoing))
    finally:
        await windows.aclose()  # as viser: the generator's cleanup runs now


def set_quietly(handle: Any, value: Any) -> None:
    """Show ``value`` in GUI input ``handle`` (one client's box) without calling its
    ``on_update`` callbacks: what ``handle.value = value`` sends, no more.

    Why private: viser's value setter calls every update callback for a programmatic
    change too, and schedules an ``async`` one on the event loop
    (``run_coroutine_threadsafe``). The page's boxes answer a change that no browser
    made by putting back what the page shows, which it has just set; for every viewer
    in every sync that was a second message and a scheduled task for nothing. A viser
    without ``_impl.value`` or ``_queue_update``'s interface gets the public setter.
    """
    from viser._messages import GuiUpdateMessage

    try:
        impl = handle._impl
        current = impl.value
        queue = impl.gui_api._websock_interface.queue_message
        removed = bool(getattr(impl, "removed", False))
    except AttributeError:  # pragma: no cover - another viser
        handle.value = value
        return
    if removed or isinstance(value, np.ndarray) or getattr(impl, "is_button", False):
        handle.value = value  # viser's own checks and casts
        return
    new = type(current)(value)
    if current == new:
        return
    queue(GuiUpdateMessage(impl.uuid, {"value": new}))
    impl.value = new
    impl.update_timestamp = time.time()


def force_transform_pose(
    gizmo: viser.TransformControlsHandle, position: np.ndarray, wxyz: np.ndarray
) -> None:
    """Put ``gizmo`` at ``(position, wxyz)`` and send it even if viser believes it is
    there already.

    Why private: a handle's setter sends nothing when the new value equals the stored
    one, but a client may have stored junk there (wrong length, strings) that the
    browser never showed. The stored pose in ``gizmo._impl`` is written and both pose
    messages queued directly (what the setters send; a viser without these names gets
    the setters after invalidating the stored pose).
    """
    from viser import _messages
    from viser._scene_api import cast_vector

    impl = gizmo._impl
    p: tuple[float, float, float] = cast_vector(np.asarray(position, dtype=float), 3)
    q: tuple[float, float, float, float] = cast_vector(np.asarray(wxyz, dtype=float), 4)
    try:
        queue, name = impl.api._queue_scene_message, impl.name
        if impl.removed:
            raise RuntimeError("Cannot assign to 'position' on a removed handle.")
    except AttributeError:  # pragma: no cover - another viser
        impl.position, impl.wxyz = np.full(3, np.nan), np.full(4, np.nan)
        gizmo.position, gizmo.wxyz = np.asarray(p), np.asarray(q)
        return
    # New arrays: a client may have stored one of another length there.
    impl.position, impl.wxyz = np.array(p, dtype=float), np.array(q, dtype=float)
    queue(_messages.SetPositionMessage(name, p))
    queue(_messages.SetOrientationMessage(name, q))
