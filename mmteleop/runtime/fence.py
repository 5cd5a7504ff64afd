"""A full memory fence for the exchange's seqlocks, on every machine (issue 23, item 5).

The exchange (:mod:`~mmteleop.runtime.exchange`) publishes records with seqlocks: the
writer makes a record's sequence word odd, writes the payload, then makes the word
even; a reader keeps a copy only if the word was the same even value before and after.
That is only correct if the writer's stores, and the reader's loads, become visible in
program order. x86-64 guarantees this for these aligned words (total store order:
neither stores nor loads are reordered among themselves), so there the exchange needs
no fence and pays for none. ARM (Apple Silicon, ARM servers, 64-bit Raspberry Pi) and
POWER reorder both, so there every such step is separated by :func:`fence`: LLVM's
``fence seq_cst`` (``dmb ish`` on ARM, ``mfence`` on x86), compiled through numba's
public extension API (:func:`numba.extending.intrinsic`), which the project already
depends on. A call from Python is also a compiler barrier (it is opaque to whatever
compiled the numpy copies around it).

``MMTELEOP_EXCHANGE_FENCES=1`` (or ``0``) forces the choice, so that the portable path
is tested on x86 too.

This module must not import viser.
"""

from __future__ import annotations

import functools
import os
import platform
from collections.abc import Callable

__all__ = ["FENCES_NEEDED", "fence", "fences_needed", "load_fence"]

_IN_ORDER = ("x86_64", "amd64", "i386", "i686", "x86")
"""Machines whose stores and loads each stay in program order (total store order)."""


def fences_needed(machine: str | None = None, env: dict[str, str] | None = None) -> bool:
    """Whether the exchange must fence its seqlocks on ``machine`` (this one by default):
    not on x86, unless ``MMTELEOP_EXCHANGE_FENCES`` says otherwise (``1`` / ``0``)."""
    forced = (os.environ if env is None else env).get("MMTELEOP_EXCHANGE_FENCES", "")
    if forced in ("0", "1"):
        return forced == "1"
    return (machine or platform.machine()).lower() not in _IN_ORDER


FENCES_NEEDED = fences_needed()
"""This process's choice (read once, at import)."""


@functools.lru_cache(maxsize=None)
def load_fence() -> Callable[[], None]:
    """:func:`fence`'s compiled function (numba is imported only where fences are
    needed: never on x86 unless forced)."""
    from mmteleop.runtime._fence_jit import fence as compiled

    return compiled  # type: ignore[no-any-return]


def fence() -> None:
    """A full memory fence: every load and store before it is visible to other
    processors before any after it (about 0.1-0.2 µs from Python, once compiled:
    the seqlocks call :func:`load_fence`'s function directly)."""
    load_fence()()
