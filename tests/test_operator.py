"""Tests of the operator seat."""

from __future__ import annotations

import threading

from mmteleop.runtime import OperatorSeat


def test_operator_seat_rules() -> None:
    seat = OperatorSeat()
    assert seat.free
    assert seat.connect(1) is True  # first client becomes operator
    assert seat.connect(2) is False
    assert seat.is_operator(1) and not seat.is_operator(2)
    assert not seat.is_operator(None)
    assert seat.take_control(2) is False  # not free
    assert seat.release(2) is False  # not the operator
    assert seat.operator == 1
    assert seat.disconnect(1) is True
    assert seat.free and seat.operator is None
    assert seat.take_control(2) is True
    assert seat.take_control(2) is True  # idempotent for the holder
    assert seat.release(2) is True
    assert seat.free


def test_operator_seat_is_exclusive_under_contention() -> None:
    seat = OperatorSeat()
    winners: list[int] = []
    lock = threading.Lock()
    barrier = threading.Barrier(16)

    def claim(cid: int) -> None:
        barrier.wait()
        if seat.take_control(cid):
            with lock:
                winners.append(cid)

    threads = [threading.Thread(target=claim, args=(i,)) for i in range(16)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(winners) == 1 and seat.operator == winners[0]
