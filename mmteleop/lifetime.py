"""A child process that ends with its parent (issue 26, H3).

The page starts ``python -m mmteleop export ... --html`` for *Export HTML*; if the page
is killed, the export must not run on as an orphan. The page names itself in
:data:`PARENT_ENV`; the command line (:func:`mmteleop.cli.main`) then calls
:func:`follow_parent_from_env` first thing. On Linux the kernel sends the child SIGTERM
when its parent ends (``prctl(PR_SET_PDEATHSIG)``); elsewhere a daemon thread polls
``os.getppid()`` and ends the process once the parent is gone.

This module imports nothing of the package.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PARENT_ENV = "MMTELEOP_DIE_WITH_PARENT"
"""Environment variable: the process id of the parent this process must not outlive."""
PR_SET_PDEATHSIG = 1
"""``prctl`` option: the signal sent to this process when its parent thread ends."""
POLL_PERIOD = 0.5
"""Seconds between two looks at the parent, where ``prctl`` is not available [s]."""


def _prctl_deathsig(sig: int) -> bool:
    """Ask Linux to send ``sig`` when the parent ends; False where that is not possible."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):  # pragma: no cover - no libc prctl
        return False


def _watch(parent: int, period: float) -> None:  # pragma: no cover - not Linux
    while os.getppid() == parent:
        time.sleep(period)
    os._exit(1)


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (another user's counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - another user's process
        return True
    return True


def stale_entries(folder: str, prefix: str, sep: str) -> list[os.DirEntry[str]]:
    """This user's entries of ``folder`` named ``<prefix><pid><sep>...`` whose process
    ``pid`` is gone (never this process's): what a killed process left behind.

    Unreadable entries, other users' and names without a pid are skipped; a missing
    folder gives none.
    """
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    stale = []
    for entry in entries:
        if not entry.name.startswith(prefix):
            continue
        try:
            pid = int(entry.name[len(prefix):].split(sep)[0])
            if entry.stat(follow_symlinks=False).st_uid != os.getuid():
                continue
        except (ValueError, OSError):
            continue
        if pid != os.getpid() and not process_alive(pid):
            stale.append(entry)
    return stale


def die_with_parent(parent: int, period: float = POLL_PERIOD) -> None:
    """End this process when process ``parent`` (its parent) ends, or now if it has.

    Args:
        parent: The parent's process id, as it gave it (a parent that died before this
            call has already handed this process to another: :func:`os.getppid` differs).
        period: Poll period of the fallback watchdog [s].
    """
    armed = _prctl_deathsig(signal.SIGTERM)
    if os.getppid() != parent:  # gone already (before the kernel could be asked)
        os._exit(1)
    if not armed:  # pragma: no cover - not Linux
        threading.Thread(target=_watch, args=(parent, period), name="mmteleop-parent-watch",
                         daemon=True).start()


def follow_parent_from_env() -> None:
    """:func:`die_with_parent` of the process :data:`PARENT_ENV` names, if it names one
    (the variable is removed, so this process's own children do not inherit it)."""
    value = os.environ.pop(PARENT_ENV, "")
    if value.isdigit():
        die_with_parent(int(value))
