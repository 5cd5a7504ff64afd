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


def test_the_idle_state_request_is_opt_in_and_the_log_says_what_changed(
    tmp_path: Path, caplog: Any
) -> None:
    """Issue 25: by default no CPU is kept awake (a laptop's battery); ``--realtime``
    asks for it; either way one line says what was changed and what was not."""
    import logging

    from mmteleop.runtime.realtime import apply_realtime

    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    with caplog.at_level(logging.INFO, logger="mmteleop.runtime.realtime"):
        scheduling, idle = apply_realtime(7, device=device)
    assert idle is None and "CPUs kept awake" not in scheduling
    assert device.read_bytes() == b""  # never opened for writing
    assert any(r.getMessage().startswith("unchanged: CPU idle states")
               for r in caplog.records), caplog.text
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="mmteleop.runtime.realtime"):
        scheduling, idle = apply_realtime(7, keep_cpus_awake=True, device=device)
    try:
        assert idle is not None and idle.active and scheduling.endswith("CPUs kept awake")
        assert device.read_bytes() == (0).to_bytes(4, sys.byteorder)
        assert any(r.getMessage().startswith("changed: CPUs kept out of deep idle states")
                   for r in caplog.records), caplog.text
    finally:
        if idle is not None:
            idle.close()


def test_a_served_loop_keeps_cpus_awake_only_when_asked(monkeypatch: Any) -> None:
    from mmteleop.runtime import LoopSpec, realtime

    opened: list[Path] = []

    class Spy:
        def __init__(self, device: Path = realtime.CPU_DMA_LATENCY) -> None:
            opened.append(device)
            self.active, self.why_not = False, "a test"

        def close(self) -> None:
            pass

    monkeypatch.setattr(realtime, "IdleLatencyRequest", Spy)
    for keep, expected in ((False, 0), (True, 1)):
        opened.clear()
        loop = LoopSpec(rate=100.0, keep_cpus_awake=keep).build()
        assert loop.realtime and loop.keep_cpus_awake is keep
        loop.start()
        try:
            assert loop.wait_steps(2)
        finally:
            loop.stop()
        assert len(opened) == expected, (keep, opened)
    assert LoopSpec().keep_cpus_awake is False  # the default


def test_serve_realtime_flags_parse_and_contradict_with_one_line(capsys: Any) -> None:
    import pytest

    from mmteleop.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["serve"])
    assert args.realtime and not args.keep_cpus_awake  # SCHED_FIFO only, by default
    args = parser.parse_args(["serve", "--realtime"])
    assert args.realtime and args.keep_cpus_awake
    args = parser.parse_args(["serve", "--no-realtime"])
    assert not args.realtime and not args.keep_cpus_awake
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["serve", "--realtime", "--no-realtime"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "not allowed with argument" in err[-1]
