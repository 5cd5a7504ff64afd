"""Compiling the controller's kernel (:mod:`mmteleop.control._kernel`) and its cache.

The compiled entry points, one float64 signature each, built on the first call of the
process (thread-safe) and cached on disk by numba, with a notice on the terminal when it
is a real compile (after an install or a change) rather than a load.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mmteleop import _jit as jit_
from mmteleop.control._advance import _advance
from mmteleop.control._kernel import _control_step, _control_step_q, _solve_world

logger = logging.getLogger("mmteleop.control._kernel")

__all__ = ["Kernels", "cache_cold", "kernels"]

ENTRY_POINTS = (_control_step, _control_step_q, _solve_world, _advance)
"""The plain-Python functions :func:`kernels` compiles (numba caches each on its own)."""


@dataclass(frozen=True)
class Kernels:
    """The compiled entry points (numba dispatchers with one float64 signature each).

    Any float64 array layout is accepted (views, read-only arrays; another dtype raises
    ``TypeError``); wrong lengths are reported in the status (never read out of bounds).

    Attributes:
        control_step: :func:`mmteleop.control._kernel._control_step`.
        control_step_q: :func:`mmteleop.control._kernel._control_step_q`.
        solve: :func:`mmteleop.control._kernel._solve_world`.
        advance: :func:`mmteleop.control._advance._advance`.
        seconds: Time it took to compile them or load them from numba's cache [s].
    """

    control_step: Callable[..., np.ndarray]
    control_step_q: Callable[..., np.ndarray]
    solve: Callable[..., np.ndarray]
    advance: Callable[..., np.ndarray]
    seconds: float


_compile_lock = threading.Lock()


@functools.cache
def _compile() -> Kernels:
    t0 = time.perf_counter()
    if cache_cold():  # a cache hit is quick (a busy machine can make it seconds: no notice)
        logger.info("loading the controller kernel: a compile, after an install or a "
                    "change (some 30 s)")
    else:
        logger.debug("loading the controller kernel from numba's cache")
    F8, A1, R1, R2 = jit_.F8, jit_.A1, jit_.R1, jit_.R2
    compiled = Kernels(
        control_step=jit_.jit(_control_step, A1(R2, R2, R2, R1, R1, R1, R1, R1)),
        control_step_q=jit_.jit(_control_step_q, A1(R2, R2, R1, R1, R1, R1)),
        solve=jit_.jit(_solve_world, A1(R2, R2, R2, R1, R1, R1, R1, R1)),
        advance=jit_.jit(_advance, A1(R1, R1, F8, F8, R1)),
        seconds=time.perf_counter() - t0,
    )
    if _cache_misses(compiled) > 0:  # numba's own count: a real compile, not a slow load
        logger.info(
            "compiled the controller kernel in %.1f s (cached for later runs)", compiled.seconds
        )
    return compiled


def _cache_misses(compiled: Kernels) -> int:
    """Signatures numba compiled instead of loading them from its cache."""
    dispatchers = (compiled.control_step, compiled.control_step_q, compiled.solve,
                   compiled.advance)
    return sum(sum(getattr(d, "stats").cache_misses.values()) for d in dispatchers)


def kernels() -> Kernels:
    """The compiled kernels, compiled on the first call of the process (thread-safe).

    The machine code is cached on disk (numba's ``cache=True``, next to the source
    files or in numba's user cache directory), so only the first run after an install
    or a change compiles; later processes load it from the cache.
    """
    with _compile_lock:
        return _compile()


def cache_cold() -> bool:
    """True if numba's cache lacks some entry point for this source and numba version:
    :func:`kernels` will then compile (some 30 s), not load (under a second).

    numba has no public API for it: this reads each entry point's cache index as numba
    itself does (``numba.core.caching``: the ``.nbi`` file next to the module, or under
    ``NUMBA_CACHE_DIR``; a source changed since makes it stale). Anything unexpected
    (another numba) counts as cold. A cache of another CPU is not detected: that start
    compiles while the page says it loads.
    """
    try:
        from numba.core.caching import FunctionCache

        return any(not FunctionCache(fn)._cache_file._load_index() for fn in ENTRY_POINTS)
    except Exception:  # numba's internals changed: assume the worst
        return True
