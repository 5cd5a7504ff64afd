"""The controller's kernel compiled into numba's cache in a process of its own (issue 25,
item 8), so that ``serve`` can answer browsers while it compiles.

After an install or a change the kernel (:func:`mmteleop.control._compile.kernels`) is a
real compile of some 30 s, which holds the GIL of the process doing it and cannot be
interrupted (LLVM runs in C). :class:`KernelWarmup` does it in a short-lived child that
writes numba's on-disk cache and exits; the page's process and the loop's then load the
kernel from that cache in under a second. A warm cache (:func:`cache_cold` False) starts
no child at all. A stop (Ctrl-C, SIGTERM) ends the child at once: numba writes its cache
files atomically, so a killed compile leaves no half-written entry.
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

from mmteleop.control._compile import cache_cold
from mmteleop.exceptions import one_line
from mmteleop.lifetime import die_with_parent

__all__ = ["KernelWarmup", "cache_cold", "compile_kernels"]


MAX_ERROR = 300
"""Longest error line the compile process reports [characters]."""


def compile_kernels() -> float:
    """Compile (or load) the kernel; seconds it took."""
    from mmteleop.control._compile import kernels

    return kernels().seconds


def _compile_child(conn: Any, compile_fn: Callable[[], float], parent: int) -> None:
    """Entry point of the compile process: compile, say how long or why not, exit (at
    once if the page's process ends: no orphan compiling on)."""
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the page, which ends us
    try:
        conn.send(("ok", compile_fn()))
    except BaseException as exc:  # one line for the page and the terminal
        line = f"{type(exc).__name__}: {one_line(exc)}"
        conn.send(("error", line if len(line) <= MAX_ERROR else line[:MAX_ERROR - 1] + "…"))
        sys.exit(1)


class KernelWarmup:
    """Compiles the kernel in a child process if numba's cache is cold (module doc).

    Args:
        cold: Whether the cache is cold (default: :func:`cache_cold`); False starts no
            child, and :meth:`wait` is done at once.
        compile_fn: What the child runs (a module-level function, for pickling):
            :func:`compile_kernels`, or a test's.
    """

    def __init__(self, cold: bool | None = None,
                 compile_fn: Callable[[], float] = compile_kernels) -> None:
        self.cold = cache_cold() if cold is None else bool(cold)
        self.started = time.monotonic()
        self.error: str | None = None
        """Why the compile failed (one line), once :meth:`wait` returned True."""
        self.seconds: float | None = None
        """How long the child's compile took [s], once done."""
        self.process: multiprocessing.process.BaseProcess | None = None
        self._conn: multiprocessing.connection.Connection | None = None
        if self.cold:
            ctx = multiprocessing.get_context("spawn")  # the page has threads: no fork
            recv, send = ctx.Pipe(duplex=False)
            self.process = ctx.Process(target=_compile_child, args=(send, compile_fn, os.getpid()),
                                       name="mmteleop-compile", daemon=True)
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
        if process.is_alive():
            return False
        answer: Any = None
        try:
            if conn.poll():
                answer = conn.recv()
        except (EOFError, OSError):
            answer = None
        conn.close()
        self.process, self._conn = None, None
        if isinstance(answer, tuple) and answer[0] == "ok" and process.exitcode == 0:
            self.seconds = float(answer[1])
        elif isinstance(answer, tuple) and answer[0] == "error":
            self.error = str(answer[1])
        else:
            self.error = f"the compile process ended (exit code {process.exitcode})"
        return True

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
