"""Session set-up shared by all tests."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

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


class BrowserPool:
    """Headless Chromium instances kept for the whole session (Playwright's driver started
    once, each browser launched once), handed out by ``test_app_browser.launch``.

    A test gets browser 0, 1, ... in the order it asks (distinct browsers: one GPU process
    per simulated user); at its end every context it opened there is closed, so the next
    test starts from a browser without pages, cookies or storage. A browser that crashed
    or was closed is launched again.
    """

    def __init__(self, executable: str, args: list[str]) -> None:
        self._executable, self._args = executable, args
        self._manager: Any = None
        self._pw: Any = None
        self._browsers: list[Any] = []
        self._own: dict[str, Any] = {}

    def _launch(self, b: Any) -> Any:
        """``b`` if it is still connected, else a new browser."""
        if b is not None and b.is_connected():
            return b
        if self._pw is None:
            from playwright.sync_api import sync_playwright

            self._manager = sync_playwright()
            self._pw = self._manager.start()
        return self._pw.chromium.launch(executable_path=self._executable, headless=True,
                                        args=self._args)

    def get(self, k: int) -> Any:
        """Browser ``k`` of the pool (launched on first use)."""
        while len(self._browsers) <= k:
            self._browsers.append(None)
        self._browsers[k] = self._launch(self._browsers[k])
        return self._browsers[k]

    def own(self, key: str) -> Any:
        """A browser of its own for ``key`` (a module's shared page: never one of
        :meth:`get`'s, whose contexts each test's end closes)."""
        self._own[key] = self._launch(self._own.get(key))
        return self._own[key]

    def release(self, k: int) -> None:
        """Close every context browser ``k`` has (what a test opened there)."""
        b = self._browsers[k] if k < len(self._browsers) else None
        if b is None:
            return
        try:
            for context in list(b.contexts):
                context.close()
        except Exception:  # a crashed browser: relaunched by the next get
            self._browsers[k] = None

    def close(self) -> None:
        """Close every browser and stop Playwright's driver."""
        for b in [*self._browsers, *self._own.values()]:
            if b is not None:
                try:
                    b.close()
                except Exception:
                    pass
        self._browsers, self._own = [], {}
        if self._manager is not None:
            self._manager.__exit__(None, None, None)
        self._manager = self._pw = None


@pytest.fixture(scope="session")
def browser_pool() -> Iterator[BrowserPool]:
    """The session's :class:`BrowserPool` (nothing is started until a test asks)."""
    from test_app_browser import CHROMIUM, CHROMIUM_ARGS

    pool = BrowserPool(str(CHROMIUM), CHROMIUM_ARGS)
    try:
        yield pool
    finally:
        pool.close()
