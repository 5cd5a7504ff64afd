"""The compiled fence of :mod:`~mmteleop.runtime.fence` (imported only where fences are
needed, so that numba is not loaded for them on x86)."""

from __future__ import annotations

from typing import Any

from numba import njit, types
from numba.extending import intrinsic


@intrinsic
def _fence_seq_cst(typingctx: Any) -> Any:
    """LLVM ``fence seq_cst``: no load or store moves across it, on any machine."""
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        builder.fence("seq_cst")
        return context.get_dummy_value()

    return types.void(), codegen


def fence_py() -> None:
    """The fence as numba compiles it (no effect when called as plain Python)."""
    _fence_seq_cst()  # type: ignore[call-arg]  # numba supplies the typing context


fence = njit(types.void(), cache=True, nogil=True)(fence_py)
"""A full memory fence (``lock or`` on x86, ``dmb ish`` on ARM)."""
