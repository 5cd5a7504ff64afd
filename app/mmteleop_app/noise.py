"""What a misbehaving client may cost the server's log and memory (issue 11, W2 and W13).

* **Frames**: every connection refuses frames above :data:`MAX_FRAME_BYTES` before they
  are decoded (a browser's largest message, a GUI value or a gizmo pose, is well under
  1 kB); the connection is closed with 1009 *message too big*.
* **viser's warnings** (a mistyped value "does not match annotation", a message queued
  on a closed connection) carry the whole value and, with Python's default action, every
  distinct text is kept forever in the module's ``__warningregistry__``. They are
  turned into rate-limited one-line log messages (``always`` action: nothing is
  remembered per text).
* **Mistyped GUI values** (``"abc"`` for ε: viser's cast to the input's type fails
  inside its own handler, issue 26, H1) were an unretrieved-task traceback each; now one
  line per 10 s with a count, the sender's control is sent its current value again and
  the sender gets a short notice (at most one per :data:`NOTICE_PERIOD`).
* **Connection handler failures** (a frame that is not msgpack, a message viser cannot
  build) were logged by ``websockets`` with a full traceback each; now one line per kind
  per 10 s, with a count.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import warnings
from typing import Any

from mmteleop.runtime import RateLimitedLog

from ._viser_private import resend_gui_value

MAX_FRAME_BYTES = 64 * 1024
"""Largest websocket frame a client may send [bytes]."""
PERIOD = 10.0
"""Shortest time between two log lines of one kind [s]."""

NOTICE_PERIOD = 2.0
"""Shortest time between two "Invalid value" notices to one client [s]."""

logger = logging.getLogger("mmteleop_app.clients")

_log = RateLimitedLog(logger, PERIOD)


class _State:
    lock = threading.Lock()
    filtered_loggers = False
    original_showwarning: Any = warnings.showwarning
    next_notice: dict[int, float] = {}


def one_line(text: str, limit: int = 160) -> str:
    """``text`` on one line, at most ``limit`` characters."""
    flat = " ".join(str(text).split())
    return flat if len(flat) <= limit else flat[: limit - 1] + "…"


def _kind_of_viser_warning(text: str) -> str:
    if "does not match annotation" in text:
        return "mistyped"
    if "on a closed connection" in text:
        return "closed"
    return "viser"


def _showwarning(message: Any, category: type[Warning], filename: str, lineno: int,
                 file: Any = None, line: str | None = None) -> None:
    if "viser" in str(filename).replace("\\", "/").split("/") and issubclass(category,
                                                                            UserWarning):
        text = str(message)
        kind = _kind_of_viser_warning(text)
        if kind == "mistyped":
            _log.warn_line(kind, "a client message with a mistyped value was ignored: %s",
                         one_line(text, 120))
        else:
            _log.warn_line(kind, "viser: %s", one_line(text))
        return
    _State.original_showwarning(message, category, filename, lineno, file, line)


class _HandlerFailures(logging.Filter):
    """Turns ``websockets``' "connection handler failed" tracebacks into one rate-limited
    line each."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.exc_info or "connection handler failed" not in record.getMessage():
            return True
        exc = record.exc_info[1]
        name = type(exc).__name__ if exc is not None else "error"
        _log.warn_line(f"handler:{name}", "a client connection was dropped: %s: %s", name,
                     one_line(str(exc), 120))
        return False


def install() -> None:
    """Route viser's warnings and websockets' handler failures through the rate-limited
    one-line log (call once the server runs; calling again re-applies the warning
    filter, which ``warnings.catch_warnings`` blocks may have reset)."""
    with _State.lock:
        warnings.filterwarnings("always", category=UserWarning, module=r"viser(\.|$)")
        if warnings.showwarning is not _showwarning:
            _State.original_showwarning = warnings.showwarning
            warnings.showwarning = _showwarning
        if not _State.filtered_loggers:
            _State.filtered_loggers = True
            for name in ("websockets.server", "websockets"):
                logging.getLogger(name).addFilter(_HandlerFailures())


def refused_value(client: Any, handle: Any, exc: Exception) -> None:
    """A value ``client`` sent for ``handle`` (None: an input that is gone) could not
    be used: one rate-limited line, the control reset to its current value, a notice.

    Never raises: it runs in place of viser's handler, whose errors nobody retrieves.
    """
    label = one_line(getattr(handle, "label", None) or "a control", 40)
    _log.warn_line("gui-value", "client %s sent a mistyped value for %r, refused: %s: %s",
                   getattr(client, "client_id", "?"), label, type(exc).__name__,
                   one_line(str(exc), 120))
    if client is None or handle is None:
        return
    try:
        resend_gui_value(client, handle)
        now, cid = time.monotonic(), int(client.client_id)
        with _State.lock:
            if now < _State.next_notice.get(cid, -math.inf):
                return
            if len(_State.next_notice) > 1024:  # clients come and go: keep it bounded
                _State.next_notice.clear()
            _State.next_notice[cid] = now + NOTICE_PERIOD
        client.add_notification("Invalid value", f"{label}: not a value of the right kind; "
                                "the control shows the current value again.",
                                auto_close_seconds=4.0, color="red")
    except Exception:  # noqa: BLE001 - the client left meanwhile
        logger.debug("could not reset a refused value", exc_info=True)


def held(kind: str) -> int:
    """Lines of ``kind`` ("mistyped", "closed", "gui-value", "handler:<Exception>") held
    back since
    the last one written (for tests)."""
    return _log.held(kind)
