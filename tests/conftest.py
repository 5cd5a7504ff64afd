"""Session set-up shared by all tests."""

from __future__ import annotations

import pytest

from mmteleop.control._compile import kernels


@pytest.fixture(scope="session", autouse=True)
def compiled_kernel() -> None:
    """Compile the controller kernel (or load it from numba's cache) once, up front.

    The first run after a change of mmteleop/control/_kernel.py compiles for ~8 s; doing it here,
    before any test starts a server or CLI in a subprocess, keeps that time out of the
    subprocesses' start-up (which tests wait for with timeouts): they load the cache.
    """
    kernels()
