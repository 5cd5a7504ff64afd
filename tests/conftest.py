"""Session set-up shared by all tests."""

from __future__ import annotations

import pytest

from mmteleop.control._compile import cache_cold, kernels

COLD_START = "test_cold_start.py::test_a_cold_start"
"""The test that compiles the kernel cold in a served child (test_cold_start.py)."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """With numba's cache cold (a clean clone), the cold-start test runs first: it compiles
    the kernel in its child anyway and hands that cache to the session, whose compile
    (:func:`compiled_kernel`, on the next test) then loads it instead of compiling again."""
    if not cache_cold():
        return
    first = [item for item in items if COLD_START in item.nodeid]
    items[:] = first + [item for item in items if item not in first]


@pytest.fixture(scope="session", autouse=True)
def compiled_kernel() -> None:
    """Compile the controller kernel (or load it from numba's cache) once, up front.

    The first run after a change of mmteleop/control/_kernel.py compiles for ~8 s; doing it here,
    before any test starts a server or CLI in a subprocess, keeps that time out of the
    subprocesses' start-up (which tests wait for with timeouts): they load the cache.
    """
    kernels()
