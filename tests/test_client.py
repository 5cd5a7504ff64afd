"""One API for both loops (issue 23, item 1): the thread loop and the process loop have
every member of :class:`~mmteleop.runtime.client.LoopClient`, and nothing of the old
forwarding facades is left."""

from __future__ import annotations

import importlib.util
import inspect

import pytest

from mmteleop.runtime import ControlLoop, LoopClient, LoopGone, LoopSpec, RemoteLoop
from mmteleop.runtime.client import Calls
from mmteleop.runtime.commands import SetEps

MEMBERS = sorted(n for n in dir(LoopClient) if not n.startswith("_")) + ["rate", "dt"]


def test_the_protocol_names_what_the_page_uses() -> None:
    assert {"submit", "call", "status", "latest", "history", "ghosts", "robot", "start",
            "stop", "rate", "dt"} <= set(MEMBERS)


@pytest.mark.parametrize("make", [lambda: ControlLoop(rate=200.0),
                                  lambda: RemoteLoop(LoopSpec(rate=200.0, realtime=False))],
                         ids=["thread", "process"])
def test_both_loops_have_every_member_and_no_forwarding_setter(make: object) -> None:
    loop = make()  # type: ignore[operator]
    cls = type(loop)
    for name in MEMBERS:
        assert hasattr(cls, name) or name in vars(loop), f"{cls.__name__} lacks {name}"
    want = inspect.signature(LoopClient.submit).parameters.keys()
    assert inspect.signature(cls.submit).parameters.keys() == want
    # The requests are values, not one method per request on each loop.
    for old in ("set_eps", "set_target", "start_recording", "pause", "add_ghost",
                "recording_status", "command", "gains", "eps_source"):
        assert not hasattr(cls, old), f"{cls.__name__}.{old} is back"


def test_the_old_facades_are_gone() -> None:
    for module in ("mmteleop.runtime.facade", "mmteleop.runtime.remote_facade"):
        assert importlib.util.find_spec(module) is None
    import mmteleop.runtime.loop_process as lp

    assert not hasattr(lp, "REQUESTS") and not hasattr(lp, "loop_status")


def test_call_waits_and_a_loop_not_started_refuses_in_one_line() -> None:
    assert issubclass(ControlLoop, Calls) and issubclass(RemoteLoop, Calls)
    assert ControlLoop(rate=200.0).call(SetEps(0.25)) == 0.25
    remote = RemoteLoop(LoopSpec(rate=200.0, realtime=False))
    with pytest.raises(LoopGone, match="not running"):
        remote.call(SetEps(0.25), timeout=1.0)
