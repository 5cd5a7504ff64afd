"""The exchange never unpickles (issue 26, H6): requests, replies, status and ghosts are
JSON of plain types (mmteleop.runtime.wire); a malformed record is skipped with one
rate-limited line, never a traceback."""

from __future__ import annotations

import logging
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mmteleop.exceptions import InputError, UsageError
from mmteleop.runtime import LoopSpec, RemoteLoop
from mmteleop.runtime.commands import SetEps
from mmteleop.runtime.exchange import MALFORMED, Layout, Segment
from mmteleop.runtime.inputs import InputLimits
from mmteleop.runtime.loop_process import LoopHost
from mmteleop.runtime.session import RecordingStatus
from mmteleop.runtime.stats import LoopStats
from mmteleop.runtime.wire import Malformed, decode, encode
from mmteleop.sim.simulation import Command
from mmteleop.state import StepState


class _Creates:
    """Unpickling this creates a file (the attack's crafted pickle)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (str(self.path), "w"))


@pytest.fixture(autouse=True)
def _fresh_ratelog() -> None:
    MALFORMED._kinds.clear()  # each test sees its own first line


def _write_slot(seg: Segment, data: bytes) -> int:
    """Put ``data`` in the mailbox as the next request, as a hostile writer would."""
    mb = seg.mailbox
    with mb._lock:
        k = mb._posted + 1
        words, body = mb._req[k % mb.slots]
        body[:len(data)] = data
        words[1] = len(data)
        words[0] = k
        mb._posted = k
    return k


def _lines(caplog: pytest.LogCaptureFixture, text: str) -> list[logging.LogRecord]:
    return [r for r in caplog.records if text in r.getMessage()]


def test_values_cross_the_exchange_as_themselves() -> None:
    state = StepState(t=0.5, eps=0.3, q=np.arange(8.0), dq=np.ones(8))
    value = {
        "command": Command(np.array([1.0, 2.0, 0.5]), eps=0.25),
        "status": RecordingStatus(Path("/tmp/r.mcap"), True, 3, 100, 0.1, None, (1, 2)),
        "stats": LoopStats(200.0, 199.5, 0.1, 0.2, 0, 0, 10, 1.0),
        "pair": (1.5, "x", None, float("nan"), float("-inf")), "state": state,
        "error": InputError("eps must be finite, got nan"),
        "limits": InputLimits(),  # with its TargetLeash: in every status the loop publishes
    }
    back = decode(encode(value))
    np.testing.assert_array_equal(back["command"].p_world_target, [1.0, 2.0, 0.5])
    assert back["command"].eps == 0.25 and back["status"] == value["status"]
    assert back["stats"] == value["stats"] and back["pair"][:3] == (1.5, "x", None)
    assert np.isnan(back["pair"][3]) and back["pair"][4] == float("-inf")
    np.testing.assert_array_equal(back["state"].q, state.q)
    assert type(back["error"]) is InputError and str(back["error"]) == str(value["error"])
    assert back["limits"] == value["limits"] and back["limits"].leash is not None
    with pytest.raises(UsageError, match="cannot cross"):
        encode(object())


def test_a_pickle_or_junk_never_decodes(tmp_path: Path) -> None:
    victim = tmp_path / "created"
    for junk in (pickle.dumps(_Creates(victim)), b"", b"\x00" * 40, b'{"__dc": ["os", {}]}',
                 b'{"__nd": ["|O", [1], "AA=="]}', b'{"__dc": ["Command", {"x": 1}]}'):
        with pytest.raises(Malformed):
            decode(junk)
    assert not victim.exists()


def test_h6_a_crafted_pickle_in_a_mailbox_slot_runs_nothing_and_is_one_line(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The repro on the loop's side: a crafted pickle written into a mailbox slot."""
    victim = tmp_path / "created"
    seg = Segment(Layout(ring_slots=8, mailbox_slots=8, slot_bytes=512))
    try:
        loop = LoopSpec(rate=200.0, realtime=False).build()
        host = LoopHost(loop, seg, parent_pid=0, stop=__import__("threading").Event())
        caplog.set_level(logging.WARNING)
        for _ in range(3):
            _write_slot(seg, pickle.dumps(_Creates(victim)))
        k_good = seg.mailbox.post(SetEps(0.4))
        answers = {k: host.apply(k, item) for k, item in seg.mailbox.take()}
        assert not victim.exists()
        assert answers[k_good] == ("ok", 0.4)
        refused = [a for k, a in answers.items() if k != k_good]
        assert len(refused) == 3 and all(a is not None and a[0] == "error" for a in refused)
        assert len(_lines(caplog, "malformed request")) == 1  # rate-limited
        assert not [r for r in caplog.records if r.exc_info]
    finally:
        seg.close()


def test_h6_the_loops_process_skips_a_crafted_pickle(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """End to end: the pickle goes to the running loop's process; it creates no file,
    says so in one line, and goes on answering."""
    victim = tmp_path / "created"
    loop = RemoteLoop(LoopSpec(rate=200.0, realtime=False))
    loop.start()
    try:
        assert loop.segment is not None
        _write_slot(loop.segment, pickle.dumps(_Creates(victim)))
        assert loop.call(SetEps(0.6)) == 0.6  # taken after the pickle: the pickle was seen
    finally:
        loop.stop()
    err = capfd.readouterr().err
    assert not victim.exists()
    assert err.count("malformed request") == 1, err
    assert "Traceback" not in err


def test_h6_junk_in_the_status_is_skipped_and_the_last_status_stays(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Junk in the status blob's length (and a pickle, and JSON without the fields)
    gives no KeyError: the page keeps the last good status, with one line each."""
    victim = tmp_path / "created"
    here = LoopSpec(rate=200.0, realtime=False).build()
    seg = Segment(Layout(ring_slots=8))
    remote = RemoteLoop(LoopSpec(rate=200.0, realtime=False))
    remote.segment = seg
    try:
        here.call(SetEps(0.7))
        seg.status.write(here.status())
        assert remote.status().command.eps == 0.7
        caplog.set_level(logging.WARNING)
        words = seg.status._words
        for length in (1 << 40, -5, 0):  # junk lengths, each a new version
            words[0] += 2
            words[1] = length
            assert remote.status().command.eps == 0.7
            assert remote.status().gains == here.status().gains
        data = pickle.dumps({"command": _Creates(victim)})
        seg.status._data[:len(data)] = data
        words[1] = len(data)
        words[0] += 2
        assert remote.status().command.eps == 0.7
        seg.status.write({"command": 1})
        assert remote.status().command.eps == 0.7 and remote.status().paused is False
        assert not victim.exists()
        assert len(_lines(caplog, "malformed record")) == 1  # junk and the pickle
        assert len(_lines(caplog, "that is not a LoopStatus")) == 1
        assert not [r for r in caplog.records if r.exc_info]
    finally:
        remote.segment = None
        words = None  # no view may outlive the segment
        seg.close()

