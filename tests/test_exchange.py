"""The shared-memory exchange (mmteleop.runtime.exchange, with its state_ring and
mailbox): no torn state, requests in order and exactly once, across real processes;
each both as on x86 (no fences) and fenced as on every other machine (issue 23, item 5)."""

from __future__ import annotations

import multiprocessing
import threading
import time

import numpy as np
import pytest

from mmteleop.exceptions import UsageError
from mmteleop.runtime import _fence_jit
from mmteleop.runtime.exchange import Layout, Segment
from mmteleop.runtime.fence import fences_needed, load_fence
from mmteleop.runtime.history import History
from mmteleop.runtime.mailbox import MailboxFull
from mmteleop.runtime.state_ring import history_from_rows, pack_state, state_width, unpack_state
from mmteleop.state import StepState
from mmteleop.state_fields import layout

SPAWN = multiprocessing.get_context("spawn")
BOTH = pytest.mark.parametrize("fences", [False, True], ids=["in-order", "fenced"])


def _state(n: float, joints: int = 8) -> StepState:
    """A state whose every number is ``n`` (the quaternions too: packing never
    normalises), so a row mixing two steps shows."""
    v = lambda k: np.full(k, float(n))  # noqa: E731
    return StepState(t=n, eps=n, p_world_target=v(3), q_world_target=v(4), p_world_ee=v(3),
                     q_world_ee=v(4), e_p=v(3), e_o=v(3), base=v(3), v_x=n, omega=n, v_y=n,
                     q=v(joints), dq=v(joints), velocity_scale=n)


def _numbers(row: np.ndarray) -> np.ndarray:
    """A row without its eps-source code (where the field table puts it)."""
    return np.delete(row, layout(StepState).row(8).column("eps_source").start)


def test_pack_unpack_round_trip_keeps_every_field() -> None:
    rng = np.random.default_rng(3)
    for joints in (8, 11):
        s = StepState(t=1.25, eps=0.3, p_world_target=rng.normal(size=3),
                      q_world_target=rng.normal(size=4), p_world_ee=rng.normal(size=3),
                      q_world_ee=rng.normal(size=4), e_p=rng.normal(size=3),
                      e_o=rng.normal(size=3), base=rng.normal(size=3), v_x=0.1, omega=-0.2,
                      v_y=0.05, q=rng.normal(size=joints), dq=rng.normal(size=joints),
                      velocity_scale=0.7, eps_source="reach")
        row = np.zeros(state_width(joints))
        pack_state(s, row)
        back = unpack_state(row, joints)
        assert back.to_json_dict() == s.to_json_dict()
    odd = StepState(eps_source="something-new")
    pack_state(odd, row := np.zeros(state_width(8)))
    assert unpack_state(row, 8).eps_source == "manual"


def test_history_from_rows_equals_the_loops_history() -> None:
    states = [_state(float(k)) for k in range(5)]
    rows = np.zeros((5, state_width(8)))
    for k, s in enumerate(states):
        pack_state(s, rows[k])
    hist = History(5)
    for s in states:
        hist.push(s)
    mine, theirs = history_from_rows(rows, 8), hist.snapshot()
    assert list(mine.columns) == list(theirs.columns)
    for name in theirs.columns:
        np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name), name)


@BOTH
def test_a_row_being_written_or_rewritten_is_never_read(fences: bool) -> None:
    seg = Segment(Layout(ring_slots=4), fences=fences)
    try:
        ring = seg.ring
        ring.write(0, _state(0.0))
        assert ring.read(0).t == 0.0
        ring.seq[0] = 2 * 4 + 1  # the writer is in the middle of step 4 (same slot)
        assert ring.read_row(0) is None and ring.read_row(4) is None
        ring.write(4, _state(4.0))
        assert ring.read_row(0) is None  # lapped: step 0 is gone
        assert ring.read(4).t == 4.0
        rows, ok = ring.read_many(np.array([0, 4, 5, -1]))
        assert ok.tolist() == [False, True, False, False]
        assert ring.count == 5
    finally:
        seg.close()


def _writer(name: str, layout: Layout, seconds: float, fences: bool) -> None:
    seg = Segment(layout, name, fences=fences)
    row_states = [_state(float(k)) for k in range(64)]
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        s = row_states[n % 64]
        seg.ring.write(n, s if s.t == n else _state(float(n)))
        n += 1
    seg.status.write({"written": n})
    seg.close()


@BOTH
def test_a_reader_never_keeps_a_torn_state(fences: bool) -> None:
    """A writer process rewrites a small ring as fast as it can (every number of step n is
    n); the reader keeps only whole rows, every one of them a single step's."""
    layout = Layout(ring_slots=8)
    seg = Segment(layout, fences=fences)
    proc = SPAWN.Process(target=_writer, args=(seg.name, layout, 3.0, fences))
    proc.start()
    kept = rejected = raw_torn = 0
    try:
        while seg.ring.count < 100:
            assert proc.is_alive()
            time.sleep(0.001)
        while proc.is_alive():
            n = seg.ring.count
            for k in (n - 1, n - 4, n - 8):  # the newest, older, the one being overwritten
                row = seg.ring.read_row(k)
                raw = seg.ring.rows[k % 8].copy()
                if np.ptp(_numbers(raw)) != 0:
                    raw_torn += 1
                if row is None:
                    rejected += 1
                    continue
                kept += 1
                assert np.all(_numbers(row) == k), (k, row)
            rows, ok = seg.ring.read_many(np.arange(n - 8, n))
            for k, row in zip(np.arange(n - 8, n)[ok], rows[ok], strict=True):
                assert np.all(_numbers(row) == k)
        proc.join(10)
        assert proc.exitcode == 0
    finally:
        if proc.is_alive():
            proc.kill()
        written = seg.status.read()["written"]
        seg.close()
    assert written > 1000 and kept > 1000, (written, kept)
    assert rejected > 0  # the reader did meet rows being written, and left them out
    print(f"written {written}, kept {kept}, rejected {rejected}, raw copies torn {raw_torn}")


def _taker(name: str, layout: Layout, expected: int, fences: bool) -> None:
    """The loop's side: take requests in a loop (as the control thread does after each
    step), answer each with its number, then publish what it applied in order."""
    seg = Segment(layout, name, fences=fences)
    applied: list[tuple[int, int, int]] = []
    end = time.monotonic() + 60.0
    while len(applied) < expected and time.monotonic() < end:
        for k, (tid, i) in seg.mailbox.take():
            applied.append((k, tid, i))
            seg.mailbox.reply(k, ("ok", (tid, i)))
        time.sleep(0.0002)
    seg.status.write(applied)
    seg.close()


@BOTH
def test_requests_are_taken_in_order_exactly_once(fences: bool) -> None:
    threads, per_thread = 3, 1500
    layout = Layout(ring_slots=8, mailbox_slots=16, slot_bytes=256, blob_bytes=1 << 20)
    seg = Segment(layout, fences=fences)
    proc = SPAWN.Process(target=_taker, args=(seg.name, layout, threads * per_thread,
                                              fences))
    proc.start()
    posted: dict[int, tuple[int, int]] = {}
    lock = threading.Lock()

    def client(tid: int) -> None:
        for i in range(per_thread):
            waits = i % 50 == 0  # some wait for their answer, as a setter does
            k = seg.mailbox.post((tid, i), timeout=30.0, reply=waits)
            with lock:
                posted[k] = (tid, i)
            if waits:
                assert seg.mailbox.wait_reply(k, 30.0) == ("ok", (tid, i))

    try:
        workers = [threading.Thread(target=client, args=(t,)) for t in range(threads)]
        for w in workers:
            w.start()
        for w in workers:
            w.join(120)
        proc.join(90)
        assert proc.exitcode == 0
        applied = seg.status.read()
    finally:
        if proc.is_alive():
            proc.kill()
        seg.close()
    numbers = [k for k, _, _ in applied]
    assert numbers == list(range(1, threads * per_thread + 1))  # in order, each once
    assert {k: (tid, i) for k, tid, i in applied} == posted  # the request posted as k
    for tid in range(threads):
        mine = [i for _, t, i in applied if t == tid]
        assert mine == list(range(per_thread))  # each thread's in the order it posted


def test_a_full_mailbox_and_an_oversize_request_are_one_line_errors() -> None:
    seg = Segment(Layout(ring_slots=8, mailbox_slots=4, slot_bytes=128))
    try:
        for i in range(4):
            seg.mailbox.post(i, reply=False)
        with pytest.raises(MailboxFull, match="does not take requests"):
            seg.mailbox.post(4, timeout=0.05)
        with pytest.raises(UsageError, match="larger than"):
            seg.mailbox.post("x" * 1000)
        assert [k for k, _ in seg.mailbox.take()] == [1, 2, 3, 4]
        assert seg.mailbox.take() == []
        assert seg.mailbox.post(5) == 5  # room again (an answer to wait for)
        with pytest.raises(TimeoutError):
            seg.mailbox.wait_reply(5, 0.01)
    finally:
        seg.close()


@BOTH
def test_status_blob_versions_and_limits(fences: bool) -> None:
    seg = Segment(Layout(ring_slots=8, blob_bytes=256), fences=fences)
    try:
        other = Segment(seg.layout, seg.name, fences=fences)
        assert other.status.read() is None and other.status.version == 0
        seg.status.write({"a": 1})
        assert other.status.read() == {"a": 1} and other.status.version == 2
        seg.status.write({"a": 2})
        assert other.status.read() == {"a": 2} and other.status.version == 4
        with pytest.raises(UsageError, match="does not fit"):
            seg.status.write("x" * 1000)
        assert other.status.read() == {"a": 2}
        other.close()
        with pytest.raises(UsageError, match="not an mmteleop exchange"):
            seg.header[0] = 0
            Segment(seg.layout, seg.name)
    finally:
        seg.close()


def test_fences_are_needed_off_x86_only_unless_forced() -> None:
    for machine in ("x86_64", "AMD64", "i686"):
        assert not fences_needed(machine, env={})
    for machine in ("arm64", "aarch64", "armv7l", "ppc64le", "riscv64"):
        assert fences_needed(machine, env={})
    assert fences_needed("x86_64", env={"MMTELEOP_EXCHANGE_FENCES": "1"})
    assert not fences_needed("arm64", env={"MMTELEOP_EXCHANGE_FENCES": "0"})


def test_the_fenced_path_calls_a_real_fence_at_every_seqlock_step() -> None:
    """The compiled fence is LLVM's ``fence seq_cst`` (compiled afresh here: numba does
    not show the code of a cached function), and a fenced segment calls it between the
    steps of each seqlock."""
    import numba

    fresh = numba.njit(numba.types.void())(_fence_jit.fence_py)
    assert "fence seq_cst" in next(iter(fresh.inspect_llvm().values()))
    calls = []
    real = load_fence()

    def counting() -> None:
        calls.append(1)
        real()

    seg = Segment(Layout(ring_slots=8), fences=True)
    try:
        assert seg.ring._fence is real
        for part in (seg.ring, seg.status, seg.mailbox):
            part._fence = counting
        seg.ring.write(0, _state(0.0))
        assert len(calls) == 3  # odd | row | even | head
        assert seg.ring.read(0) is not None and len(calls) == 6
        seg.status.write({"a": 1})
        assert len(calls) == 8
        seg.mailbox.post(1, reply=False)
        assert len(calls) == 10
    finally:
        seg.close()
    plain = Segment(Layout(ring_slots=8), fences=False)
    try:
        assert plain.ring._fence is None
    finally:
        plain.close()
