"""The controller's kernel compiled into numba's cache in a process of its own (issue 25,
item 8), so that ``serve`` can answer browsers while it compiles.

After an install or a change the kernel (:func:`mmteleop.control._compile.kernels`) is a
real compile of some 30 s, which holds the GIL of the process doing it and cannot be
interrupted (LLVM runs in C). :class:`KernelWarmup` does it in a short-lived child that
writes numba's on-disk cache and exits; the loop's process (or the page's, with
``--loop-thread``) then loads the kernel from that cache in under a second. Whether the
cache is cold (:func:`cache_cold`) is asked in that child too, which exits at once if it
is warm: the page's process never imports the kernels (issue 23). A stop (Ctrl-C,
SIGTERM) ends the child at once: numba writes its cache files atomically, so a killed
compile leaves no half-written entry.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

from mmteleop.exceptions import one_line
from mmteleop.lifetime import die_with_parent

__all__ = ["KernelWarmup", "cache_cold", "compile_kernels"]


MAX_ERROR = 300
"""Longest error line the compile process reports [characters]."""


def cache_cold() -> bool:
    """:func:`mmteleop.control._compile.cache_cold` (imported here: it loads the kernels'
    modules)."""
    from mmteleop.control._compile import cache_cold as cold

    return cold()


def compile_kernels() -> float:
    """Compile (or load) the kernel; seconds it took."""
    from mmteleop.control._compile import kernels

    return kernels().seconds


def _compile_child(conn: Any, compile_fn: Callable[[], float], parent: int,
                   check: bool = False) -> None:
    """Entry point of the compile process: with ``check``, say whether the cache is cold
    and exit if not; compile, say how long or why not, exit (at once if the page's
    process ends: no orphan compiling on)."""
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the page, which ends us
    try:
        if check:
            cold = cache_cold()
            conn.send(("cold", cold))
            if not cold:
                conn.send(("ok", 0.0))
                return
        conn.send(("ok", compile_fn()))
    except BaseException as exc:  # one line for the page and the terminal
        line = f"{type(exc).__name__}: {one_line(exc)}"
        conn.send(("error", line if len(line) <= MAX_ERROR else line[:MAX_ERROR - 1] + "…"))
        sys.exit(1)


class KernelWarmup:
    """Compiles the kernel in a child process if numba's cache is cold (module doc).

    Args:
        cold: Whether the cache is cold; None (the default): the child asks
            :func:`cache_cold` first, and :attr:`cold` turns True once it says so;
            False starts no child, and :meth:`wait` is done at once.
        compile_fn: What the child runs (a module-level function, for pickling):
            :func:`compile_kernels`, or a test's.
    """

    def __init__(self, cold: bool | None = None,
                 compile_fn: Callable[[], float] = compile_kernels) -> None:
        self.cold = bool(cold)
        """Whether the cache is cold (the kernel compiles): False until the child says
        so, when it asks."""
        self.started = time.monotonic()
        self.error: str | None = None
        """Why the compile failed (one line), once :meth:`wait` returned True."""
        self.seconds: float | None = None
        """How long the child's compile took [s], once done."""
        self.process: multiprocessing.process.BaseProcess | None = None
        self._conn: multiprocessing.connection.Connection | None = None
        self._answer: Any = None
        if cold is None or cold:
            ctx = multiprocessing.get_context("spawn")  # the page has threads: no fork
            recv, send = ctx.Pipe(duplex=False)
            self.process = ctx.Process(target=_compile_child, name="mmteleop-compile",
                                       args=(send, compile_fn, os.getpid(), cold is None),
                                       daemon=True)
            self.process.start()
            send.close()
            self._conn = recv

    @property
    def elapsed(self) -> float:
        """Seconds since the warm-up started."""
        return time.monotonic() - self.started

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s]; True once done (compiled, failed: :attr:`error`,
        or nothing to compile), False while the child still compiles."""
        process, conn = self.process, self._conn
        if process is None or conn is None:
            return True
        process.join(timeout)
        self._receive(conn)
        if process.is_alive():
            return False
        answer = self._answer
        conn.close()
        self.process, self._conn = None, None
        if isinstance(answer, tuple) and answer[0] == "ok" and process.exitcode == 0:
            self.seconds = float(answer[1])
        elif isinstance(answer, tuple) and answer[0] == "error":
            self.error = str(answer[1])
        else:
            self.error = f"the compile process ended (exit code {process.exitcode})"
        return True

    def _receive(self, conn: multiprocessing.connection.Connection) -> None:
        """Read what the child sent so far: whether the cache is cold, the answer."""
        try:
            while conn.poll():
                message = conn.recv()
                if isinstance(message, tuple) and message[0] == "cold":
                    self.cold = bool(message[1])
                else:
                    self._answer = message
        except (EOFError, OSError):
            pass

    def stop(self, timeout: float = 1.0) -> None:
        """End the child now if it still compiles (SIGTERM, then SIGKILL after
        ``timeout`` [s]); idempotent."""
        process, conn = self.process, self._conn
        self.process, self._conn = None, None
        if process is None:
            return
        if process.is_alive():
            process.terminate()
            process.join(timeout)
            if process.is_alive():  # pragma: no cover - SIGTERM has its default action
                process.kill()
                process.join(timeout)
        if conn is not None:
            conn.close()
