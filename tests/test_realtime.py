"""Tests of the real-time helpers: SCHED_FIFO and the PM QoS idle-latency request."""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path
from typing import Any

from mmteleop.runtime import IdleLatencyRequest, request_realtime


def test_request_realtime_applies_fifo_or_says_why() -> None:
    """Applied: the calling thread (only) is SCHED_FIFO at that priority; refused: a
    reason to log, and the thread keeps its normal policy."""
    result: dict[str, Any] = {}

    def probe() -> None:
        result["why"] = request_realtime(7)
        if hasattr(os, "sched_getscheduler"):
            result["policy"] = os.sched_getscheduler(0)
            result["priority"] = os.sched_getparam(0).sched_priority

    th = threading.Thread(target=probe)
    th.start()
    th.join()
    why = result["why"]
    print("request_realtime:", why or "applied")
    if why is None:
        assert result["policy"] == os.SCHED_FIFO and result["priority"] == 7
        # Per thread: the test's own thread is untouched.
        assert os.sched_getscheduler(0) != os.SCHED_FIFO
    else:
        assert isinstance(why, str) and why
        assert result.get("policy", 0) != getattr(os, "SCHED_FIFO", -1)


def test_idle_latency_request_writes_zero_and_ends_on_close(tmp_path: Path) -> None:
    device = tmp_path / "cpu_dma_latency"  # a stand-in for the PM QoS device
    device.write_bytes(b"")
    req = IdleLatencyRequest(device)
    assert req.active and req.why_not is None
    assert device.read_bytes() == (0).to_bytes(4, sys.byteorder)  # 0 us, native int32
    req.close()
    req.close()  # idempotent
    assert not req.active
    missing = IdleLatencyRequest(tmp_path / "absent")
    assert not missing.active and "not present" in str(missing.why_not)
    missing.close()
