"""mmteleop.runtime.access.take_control: who gets the operator seat when pressing
*Take control* (the decision the page only shows)."""

from __future__ import annotations

from mmteleop.runtime import OperatorAccess, OperatorSeat
from mmteleop.runtime.access import TakeOutcome, take_control

TOKEN = "s3cret-token-for-tests"


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_without_token_the_free_seat_is_granted_and_a_taken_one_refused() -> None:
    access, seat = OperatorAccess(None), OperatorSeat(auto_assign=False)
    first = take_control(access, seat, 1, "")
    assert first.granted and not first.token_checked
    assert seat.operator == 1
    again = take_control(access, seat, 1, "")  # the operator pressing again keeps it
    assert again.granted and seat.operator == 1
    other = take_control(access, seat, 2, "")
    assert other.outcome is TakeOutcome.SEAT_TAKEN and not other.token_checked
    assert seat.operator == 1


def test_an_occupied_seat_is_refused_before_the_token_is_looked_at() -> None:
    clock = _Clock()
    access = OperatorAccess(TOKEN, base_backoff=1.0, clock=clock)
    seat = OperatorSeat(auto_assign=False)
    assert take_control(access, seat, 1, TOKEN).granted
    refused = take_control(access, seat, 2, "wrong")
    assert refused.outcome is TakeOutcome.SEAT_TAKEN
    assert not refused.token_checked  # the typed text stays, no try is spent
    assert access.total_failures == 0


def test_wrong_tokens_are_refused_and_then_throttled() -> None:
    clock = _Clock()
    access = OperatorAccess(TOKEN, base_backoff=1.0, max_backoff=8.0, clock=clock)
    seat = OperatorSeat(auto_assign=False)
    wrong = take_control(access, seat, 7, "nope")
    assert wrong.outcome is TakeOutcome.WRONG_TOKEN and wrong.token_checked
    assert wrong.failures == 1 and wrong.retry_after == 1.0
    clock.t += 0.5
    throttled = take_control(access, seat, 7, TOKEN)  # right token, inside the window
    assert throttled.outcome is TakeOutcome.THROTTLED and throttled.token_checked
    assert throttled.retry_after == 0.5
    assert seat.free
    clock.t += 0.6
    granted = take_control(access, seat, 7, TOKEN)
    assert granted.granted and granted.token_checked
    assert seat.operator == 7
