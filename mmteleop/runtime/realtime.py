"""Real-time scheduling of the control thread: ``SCHED_FIFO`` and the PM QoS idle latency.

Both are Linux facilities that need privileges (root or ``CAP_SYS_NICE``); everything here
says why not instead of raising, so the loop can log it and run without.

By default (``mmteleop serve``) only ``SCHED_FIFO`` is asked for: it changes nothing
but the order in which this machine's threads run, and ends with the loop. The
idle-latency request (CPUs kept out of deep idle states, which costs power: a
laptop's battery drains) is opt-in, ``serve --realtime`` (issue 25). Both say on the
terminal what they changed, and that it ends when the loop stops.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

logger = logging.getLogger(__name__)

REALTIME_PRIORITY = 10
"""``SCHED_FIFO`` priority of a real-time control thread (1-99): above every normally
scheduled thread of the machine, below the kernel's interrupt threads (50)."""

CPU_DMA_LATENCY = Path("/dev/cpu_dma_latency")
"""Linux's PM QoS device: while a process holds it open with a value written, no CPU
enters an idle state whose exit latency exceeds that many microseconds."""


class IdleLatencyRequest:
    """Keep every CPU out of idle states it is slow to wake from, while this is open.

    Writes 0 [us] to :data:`CPU_DMA_LATENCY`, as real-time latency tools (``cyclictest``)
    do: an idle CPU then polls instead of halting, so a sleeping control thread, or one
    waiting for the GIL, is back on a CPU within microseconds. The price is power: idle
    CPUs keep running. It needs root (the device is ``0600``); the request ends when
    :meth:`close` is called or the process exits.

    Args:
        device: The PM QoS device (a stand-in file in tests).

    Attributes:
        why_not: None if the request is in force, else why not (a short phrase).
    """

    def __init__(self, device: Path = CPU_DMA_LATENCY) -> None:
        self._fd: int | None = None
        self.why_not: str | None = None
        try:
            fd = os.open(device, os.O_WRONLY)
        except OSError as exc:
            self.why_not = (f"{device} not present" if isinstance(exc, FileNotFoundError)
                            else f"{device}: {exc.strerror or exc}")
            return
        try:
            os.write(fd, (0).to_bytes(4, sys.byteorder))
        except OSError as exc:
            os.close(fd)
            self.why_not = f"{device}: {exc.strerror or exc}"
            return
        self._fd = fd

    @property
    def active(self) -> bool:
        """True while the request is in force."""
        return self._fd is not None

    def close(self) -> None:
        """End the request (idempotent)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def request_realtime(priority: int = REALTIME_PRIORITY) -> str | None:
    """Give the calling thread real-time scheduling: ``SCHED_FIFO`` at ``priority``.

    A ``SCHED_FIFO`` thread runs as soon as its sleep ends, before any normally
    scheduled thread or process (the display thread, viser, browsers on the same
    machine), and its sleeps end without the kernel's timer slack.

    Args:
        priority: ``SCHED_FIFO`` priority (1-99).

    Returns:
        None if applied, else why not (a short phrase for a log line): not Linux, not
        permitted (needs root or ``CAP_SYS_NICE``; containers often refuse it), ...
    """
    setter = getattr(os, "sched_setscheduler", None)
    policy = getattr(os, "SCHED_FIFO", None)
    if setter is None or policy is None:
        return f"not available on {sys.platform}"
    try:
        setter(0, policy, os.sched_param(int(priority)))  # 0: the calling thread
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        if isinstance(exc, PermissionError):
            reason = f"not permitted ({reason}; needs root or CAP_SYS_NICE)"
        return str(reason)
    return None


def apply_realtime(priority: int, keep_cpus_awake: bool = False,
                   device: Path = CPU_DMA_LATENCY) -> tuple[str, IdleLatencyRequest | None]:
    """Ask for real-time scheduling of the calling thread and, with ``keep_cpus_awake``,
    for CPUs that wake at once.

    Logs one line saying what was changed for the priority (:func:`request_realtime`)
    and one for the CPU idle states (:class:`IdleLatencyRequest`, or that they were
    left alone); neither raises when refused.

    Args:
        priority: ``SCHED_FIFO`` priority (1-99).
        keep_cpus_awake: Also write 0 us to the PM QoS ``device`` while the loop runs
            (``serve --realtime``).
        device: The PM QoS device (a stand-in file in tests).

    Returns:
        How the thread is now scheduled (``"SCHED_FIFO 10"`` or ``"normal (real-time
        refused: why)"``, with ``", CPUs kept awake"`` while the idle-latency request is
        in force), and that request (None when not asked for), to close when the
        real-time work ends.
    """
    why = request_realtime(priority)
    if why is None:
        scheduling = f"SCHED_FIFO {priority}"
        logger.info("changed: the control thread runs real-time (SCHED_FIFO, priority "
                    "%d) while the loop runs (--no-realtime: not)", priority)
    else:
        scheduling = f"normal (real-time refused: {why})"
        logger.warning("control thread: real-time scheduling unavailable (%s); running "
                       "at normal priority, expect late steps at high rates", why)
    if not keep_cpus_awake:
        logger.info("unchanged: CPU idle states are the system's (--realtime keeps CPUs "
                    "out of deep idle states: steadier steps, more power)")
        return scheduling, None
    idle = IdleLatencyRequest(device)
    if idle.active:
        scheduling += ", CPUs kept awake"
        logger.info("changed: CPUs kept out of deep idle states while the loop runs "
                    "(PM QoS, %s = 0 us; it costs power, ends when the loop stops)",
                    device)
    else:
        logger.warning("--realtime: CPUs not kept awake (%s); CPU idle states left to "
                       "the system", idle.why_not)
    return scheduling, idle
