"""The page's *Export HTML*: the last recording as an offline HTML file, sent to a browser.

Each request runs ``mmteleop export REC --html`` in a child process at low priority
(``nice``), not in the page's process: reading a long recording and serializing its
frames is seconds of Python, which in-process would take the GIL from the control
thread. One export per browser at a time and at most :data:`MAX_EXPORTS` at once; the
file (a few MB at most: the export caps its frames) is then sent to that browser only.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mmteleop.lifetime import PARENT_ENV, stale_entries

logger = logging.getLogger(__name__)

__all__ = ["EXPORT_TIMEOUT", "MAX_EXPORTS", "SHARE", "HtmlShare", "sweep_stale_shares"]

MAX_EXPORTS = 2
"""Exports running at once, over all browsers."""
EXPORT_TIMEOUT = 600.0
"""Seconds after which an export is given up [s]."""

FOLDER_PREFIX = "mmteleop-share-"
"""An export's temporary folder: ``mmteleop-share-<page's pid>-<random>``."""

Notify = Callable[[str, str, str], object]
"""``notify(title, body, color)``: a notification in the requesting browser."""
Send = Callable[[Any, str, bytes], "str | None"]
"""``send(client, filename, content)``: start sending a file; None, or why not."""


def _send_whole(client: Any, filename: str, content: bytes) -> str | None:
    client.send_file_download(filename, content, save_immediately=True)
    return None


class HtmlShare:
    """Runs the *Export HTML* requests of a page's browsers.

    Args:
        command: The command line before ``export`` (default: this Python running
            ``-m mmteleop``, at ``nice`` 10 where ``nice`` exists).
    """

    def __init__(self, command: list[str] | None = None) -> None:
        if command is None:
            command = [sys.executable, "-m", "mmteleop"]
            nice = shutil.which("nice")
            if nice is not None:
                command = [nice, "-n", "10", *command]
        self._command = command
        self._lock = threading.Lock()
        self._busy: set[int] = set()
        self.threads: list[threading.Thread] = []
        """The export threads started (tests join them)."""

    def request(self, client: Any, recording: Path | None, notify: Notify,
                send: Send = _send_whole) -> bool:
        """Start exporting ``recording`` for ``client`` (a viser ClientHandle); False
        (and a notification) if there is nothing to export or it must wait.

        ``send`` delivers the file (the page passes its paced
        :class:`~mmteleop_app.downloads.Downloads`; the default queues it whole)."""
        if recording is None:
            notify("Nothing to export", "Record a session first.", "yellow")
            return False
        key = id(client)  # the connection (client ids repeat across servers)
        with self._lock:
            if key in self._busy:
                notify("Export running", "Your previous export is still being made.",
                       "yellow")
                return False
            if len(self._busy) >= MAX_EXPORTS:
                notify("Exports busy", "Other viewers are exporting; try again shortly.",
                       "yellow")
                return False
            self._busy.add(key)
        notify("Exporting", f"Making {recording.stem}.html …", "blue")
        thread = threading.Thread(target=self._run,
                                  args=(key, client, recording, notify, send),
                                  name="mmteleop-share", daemon=True)
        self.threads.append(thread)
        thread.start()
        return True

    def _run(self, key: int, client: Any, recording: Path, notify: Notify,
             send: Send) -> None:
        try:
            with tempfile.TemporaryDirectory(prefix=f"{FOLDER_PREFIX}{os.getpid()}-") as folder:
                out = Path(folder) / f"{recording.stem}.html"
                proc = subprocess.run(
                    [*self._command, "export", str(recording), "--html", str(out),
                     "--title", recording.stem],
                    capture_output=True, text=True, timeout=EXPORT_TIMEOUT, check=False,
                    # it ends with this process, however this one ends (issue 26, H3)
                    env=dict(os.environ, **{PARENT_ENV: str(os.getpid())}))
                if proc.returncode != 0:
                    lines = (proc.stderr or proc.stdout or "failed").strip().splitlines()
                    notify("Export failed", lines[-1] if lines else "failed", "red")
                    return
                content = out.read_bytes()
            refusal = send(client, f"{recording.stem}.html", content)
            if refusal is not None:
                notify("Export not sent", refusal, "yellow")
                return
            notify("Exported", f"{recording.stem}.html, {len(content) / 1e6:.1f} MB", "green")
        except Exception as exc:  # the client left, timeout, disk full: say it, keep serving
            logger.warning("HTML export of %s failed: %s", recording, exc)
            notify("Export failed", str(exc).splitlines()[0] if str(exc) else "failed", "red")
        finally:
            with self._lock:
                self._busy.discard(key)


def sweep_stale_shares(folder: str | None = None) -> list[str]:
    """Remove this user's export folders whose page is gone (a killed page leaves its
    folder; its export child ended with it); called at start. Folders of a page that
    runs, of another user, or not named ``mmteleop-share-<pid>-...`` are left alone.

    Args:
        folder: Where to look (default: :func:`tempfile.gettempdir`).

    Returns:
        The names removed.
    """
    removed: list[str] = []
    for entry in stale_entries(folder or tempfile.gettempdir(), FOLDER_PREFIX, "-"):
        if entry.is_dir(follow_symlinks=False):
            shutil.rmtree(entry.path, ignore_errors=True)
            removed.append(entry.name)
    if removed:
        logger.info("removed %d export folder(s) left by killed pages", len(removed))
    return sorted(removed)


SHARE = HtmlShare()
"""The exports of this process's pages."""
