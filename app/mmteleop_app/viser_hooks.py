"""Whether this viser has every private name the page's guards rely on (issue 23, item 6).

:mod:`._viser_private` reaches into viser for what its public API does not offer; each
of those hooks falls back quietly where viser keeps things elsewhere. Some of them are
guards: without them the page loses a protection against misbehaving browsers (the
64-KiB frame cap, the per-address token back-off, the paced downloads, the failed-cast
guard). :func:`check_hooks` looks for every name they need when a page starts, before
any browser connects. What is missing is one line on the terminal; off loopback the
page refuses to serve without its guards (a viser outside the tested range, see
``pyproject.toml``, is the likely cause).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

from mmteleop.exceptions import UsageError
from mmteleop.runtime import is_loopback_host

from ._viser_fanout import frames_available

logger = logging.getLogger(__name__)

TESTED_VISER = ">=1.1.1,<1.2"
"""The viser versions the hooks are tested on (``pyproject.toml`` pins the same)."""


@dataclass(frozen=True)
class Hook:
    """One private hook and what it guards.

    Attributes:
        name: The hook's function(s) in :mod:`._viser_private`.
        guards: What the page loses without it (one short phrase).
        probe: True if a server has what the hook needs (no browser required).
        guard: False for a hook that only saves work (its absence is said, never a
            reason to refuse serving).
    """

    name: str
    guards: str
    probe: Callable[[viser.ViserServer], bool]
    guard: bool = True


def _ws(server: viser.ViserServer) -> Any:
    return getattr(server, "_websock_server", None)


def _messages(*names: str) -> bool:
    from viser import _messages

    return all(hasattr(_messages, n) for n in names)


def _client_buffers() -> bool:
    from viser import infra

    conn = getattr(infra, "WebsockClientConnection", None)
    return conn is not None and callable(getattr(conn, "get_message_buffer", None))


def _gui_update_handler(server: viser.ViserServer) -> bool:
    handlers = getattr(_ws(server), "_incoming_handlers", None)
    if not isinstance(handlers, dict) or not hasattr(server.gui, "_handle_gui_updates"):
        return False
    from viser._messages import GuiUpdateMessage

    return GuiUpdateMessage in handlers


def _broadcast_event(server: viser.ViserServer) -> bool:
    event = getattr(getattr(_ws(server), "_broadcast_buffer", None), "message_event", None)
    return event is not None and hasattr(event, "_waiters") and hasattr(event, "_value")


HOOKS: tuple[Hook, ...] = (
    Hook("cap_incoming_frames, remote_address",
         "the 64-KiB cap on a browser's frames and the per-address token back-off",
         lambda s: isinstance(getattr(_ws(s), "_live_connections", None), dict)),
    Hook("guard_gui_updates", "one counted line instead of a traceback for a mistyped value",
         _gui_update_handler),
    Hook("make_server_thread_safe, make_client_thread_safe",
         "viser's message buffers woken safely from the display thread",
         lambda s: _broadcast_event(s) and _client_buffers()),
    Hook("gate_broadcast, request_ack, on_ack", "per-browser flow control of the scene",
         lambda s: callable(getattr(getattr(_ws(s), "_broadcast_buffer", None),
                                    "window_generator", None))
         and callable(getattr(_ws(s), "register_handler", None))
         and _messages("LocalStorageGetItemRequestMessage",
                       "LocalStorageGetItemResponseMessage")),
    Hook("queue_file_start, queue_file_part, transfer_pending", "paced downloads",
         lambda s: _client_buffers()
         and _messages("FileTransferStartDownload", "FileTransferPart")),
    Hook("share_broadcast_frames", "each broadcast encoded once for all viewers (CPU only)",
         frames_available, guard=False),
)
"""Every guard of :mod:`._viser_private` and its probe, and the one hook of
:mod:`._viser_fanout` that only saves CPU (``guard=False``: said when missing, never a
reason to refuse serving; the page then takes viser's own path)."""


def missing_hooks(server: viser.ViserServer) -> list[Hook]:
    """The hooks whose names ``server``'s viser lacks (a probe that fails counts)."""
    missing = []
    for hook in HOOKS:
        try:
            ok = bool(hook.probe(server))
        except Exception:  # noqa: BLE001 - a viser that differs: the hook is missing
            ok = False
        if not ok:
            missing.append(hook)
    return missing


def check_hooks(server: viser.ViserServer, host: str) -> None:
    """Say in one line which guards this viser lacks; refuse off loopback without them.

    Raises:
        UsageError: a guard is missing and ``host`` is not a loopback address.
    """
    missing = missing_hooks(server)
    if not missing:
        return
    what = "; ".join(f"{h.name} ({h.guards})" for h in missing)
    line = (f"viser {getattr(viser, '__version__', '?')} lacks the private names of: "
            f"{what}; the tested viser is {TESTED_VISER}")
    if not is_loopback_host(host) and any(h.guard for h in missing):
        raise UsageError(f"{line}: refusing to serve on {host} without these guards "
                         f"(pip install 'viser{TESTED_VISER}', or serve on 127.0.0.1)")
    logger.warning("%s (the page starts without them)", line)
    print(f"mmteleop: warning: {line}", flush=True)
