"""A Python master device driving the loop: ``mmteleop serve --master SCRIPT.py``.

:class:`MasterFeed` reads a :class:`~mmteleop.runtime.master.MasterInput` on a thread of
its own at the device's rate (capped at ``MasterSettings.max_rate``), integrates each
sample (:class:`~mmteleop.runtime.master.MasterIntegrator`, on the loop's leash) and
posts the target and ε to the loop as requests that are never waited for
(:class:`~mmteleop.runtime.replies.LatestOnly`: at most one out per key, the newest
waiting). A ``read`` that raises counts as the dead-man released (one log line per
10 s); so does a stopped feed.

A script device is the server's own input, trusted like its command line: it drives
whenever its dead-man is held, whoever holds the page's operator seat.

:func:`load_master` loads ``SCRIPT.py``: a file defining ``make_master()`` that returns
the device (see ``examples/circle_master.py``).
"""

from __future__ import annotations

import importlib.util
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.exceptions import UsageError, one_line
from mmteleop.runtime.commands import SetEps, SetTarget
from mmteleop.runtime.master import (
    MAX_DEVICE_RATE,
    MasterInput,
    MasterIntegrator,
    MasterSample,
    MasterSettings,
)
from mmteleop.runtime.ratelog import RateLimitedLog
from mmteleop.runtime.replies import LatestOnly

logger = logging.getLogger(__name__)

View = Callable[[], tuple[Any, Any]]
"""Returns the camera's view direction and screen-up (3,) each (or None, None)."""


class MasterFeed:
    """Reads ``device`` and drives ``loop``'s target with it (see the module docstring).

    Args:
        loop: The served loop (``submit``, ``command``, ``latest``, ``limits``).
        device: The device.
        settings: Speeds, dead zone, rate cap.
        view: The camera for samples in the ``"view"`` frame; default: looking along +y.
    """

    def __init__(self, loop: Any, device: MasterInput,
                 settings: MasterSettings | None = None, view: View | None = None) -> None:
        self.loop, self.device = loop, device
        self.settings = settings or MasterSettings()
        limits = loop.status().limits
        self.integrator = MasterIntegrator(self.settings, limits.leash,
                                           (limits.target_min, limits.target_max))
        self.view = view or (lambda: (None, None))
        self.name = str(getattr(device, "name", type(device).__name__))[:60]
        rate = float(getattr(device, "rate", 50.0))
        self.period = 1.0 / min(max(rate, 1.0), self.settings.max_rate, MAX_DEVICE_RATE)
        self.requests = LatestOnly(loop.submit, logger)
        self.latencies: deque[float] = deque(maxlen=2000)
        """Device read to the loop's answer [ms]."""
        self.samples = 0
        self.on_move: Callable[[str], None] | None = None
        """Called with :attr:`name` each time the device moves the target (the
        demonstrations' ``input_device``); None: nothing."""
        self._log = RateLimitedLog(logger)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> MasterFeed:
        """Start reading (returns self)."""
        self._thread = threading.Thread(target=self._run, name="mmteleop-master", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop reading (the target holds) and close the device if it can be closed."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        close = getattr(self.device, "close", None)
        if callable(close):
            try:
                close()
            except Exception as exc:
                logger.warning("master %s: close failed: %s", self.name, one_line(exc))

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            self.poll(time.monotonic())
            next_t += self.period
            delay = next_t - time.monotonic()
            if delay < -self.period:  # fell behind: no burst
                next_t, delay = time.monotonic(), 0.0
            self._stop.wait(max(0.0, delay))

    def poll(self, now: float) -> None:
        """Read the device once and post what it changes (the thread's body)."""
        try:
            sample = self.device.read()
            if not isinstance(sample, MasterSample):
                raise TypeError(f"read() returned {type(sample).__name__}, not a MasterSample")
        except Exception as exc:
            self._log.line(logging.WARNING, "read", "master %s: %s (dead-man released)",
                           self.name, one_line(exc))
            sample = MasterSample()
        self.samples += 1
        loop = self.loop
        status = loop.status()
        if status.scenario_active:
            sample = MasterSample()
        cmd = status.command
        forward, up = self.view()
        t_wall = time.time()
        step = self.integrator.step(
            sample, now, target=(cmd.p_world_target, cmd.q_world_target),
            ee_position=loop.latest.p_world_ee, eps_now=float(cmd.eps),
            forward=forward, screen_up=up)
        if step is None:
            return
        if step.moved:
            if self.on_move is not None:
                self.on_move(self.name)
            self.requests.send("master", SetTarget(step.p, step.q),
                               answered=lambda f, latest: self._answered(f, latest, t_wall))
        if step.eps is not None and status.eps_source == "manual":
            self.requests.send("master eps", SetEps(step.eps))

    def _answered(self, fut: Future[Any], latest: bool, t_wall: float) -> None:
        try:
            p, q = fut.result()
        except Exception:
            self.integrator.release()
            return
        self.latencies.append((time.time() - t_wall) * 1000.0)
        if latest:
            mine = self.integrator.pose
            if not np.allclose(np.asarray(p, float), mine[0], atol=1e-9):
                same_q = np.allclose(np.asarray(q, float), mine[1], atol=1e-9)
                self.integrator.resync(p, None if same_q else q)


def load_master(path: str | Path) -> MasterInput:
    """The device of ``serve --master SCRIPT.py``: ``make_master()`` of that file.

    Raises:
        UsageError: no such file, it fails to import, has no ``make_master``, or what
            that returns is not a :class:`~mmteleop.runtime.master.MasterInput` (one line).
    """
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"master script not found: {path}")
    spec = importlib.util.spec_from_file_location(f"mmteleop_master_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise UsageError(f"cannot load master script {path}")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
        make = getattr(module, "make_master", None)
        if not callable(make):
            raise UsageError(f"master script {path} defines no make_master()")
        device = make()
    except UsageError:
        raise
    except (Exception, SystemExit) as exc:
        raise UsageError(f"master script {path}: {one_line(exc)}") from None
    if not isinstance(device, MasterInput):
        raise UsageError(f"master script {path}: make_master() must return an object with "
                         "name, rate and read() (mmteleop.MasterInput)")
    return device
