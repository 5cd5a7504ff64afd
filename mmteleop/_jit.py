"""numba compilation of the library's plain-Python helpers: the options in one place.

A helper is written once, as plain Python on floats and float64 arrays that numba can
compile (no numpy calls on small arrays, no Python objects). The numpy side calls it
as it is; the compiled side wraps the same function object with :func:`jit`, so the
two run the same operations in the same order (the same bits: tests/test_kernel.py).

Compiled code is cached on disk (``cache=True``) and runs without the GIL
(``nogil=True``). numba checks a cache entry against the source file of the function
it compiled only, not against the files of the helpers that function calls: after
editing a helper, a stale cache is possible until the caller's file changes too
(clear it with ``find mmteleop -name '*.nbi' -delete``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba as nb

F8 = nb.float64
"""A float64 scalar."""
A1 = nb.float64[:]
"""A writable float64 vector (results)."""
A2 = nb.float64[:, :]
"""A writable float64 matrix (results)."""
R1 = nb.types.Array(nb.float64, 1, "A", readonly=True)
"""An input float64 vector: any layout, writable or not (a writable array converts)."""
R2 = nb.types.Array(nb.float64, 2, "A", readonly=True)
"""An input float64 matrix: any layout, writable or not."""


def jit(fn: Callable[..., Any], signature: Any = None) -> Any:
    """``fn`` compiled by numba (nopython, cached, without the GIL).

    Args:
        fn: A plain-Python helper (numba-compatible).
        signature: One explicit signature (compiled now), or None: compiled for the
            argument types of each first call (and when a compiled caller needs it).

    Returns:
        The numba dispatcher.
    """
    if signature is None:
        return nb.njit(cache=True, nogil=True)(fn)
    return nb.njit(signature, cache=True, nogil=True)(fn)
