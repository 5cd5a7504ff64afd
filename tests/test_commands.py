"""The loop's requests and status as values (issue 23, item 1): each request does what
its setter does, crosses the process exchange as itself, and the status reads back what
was applied."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mmteleop import runtime
from mmteleop.exceptions import InputError
from mmteleop.runtime import ControlLoop
from mmteleop.runtime.commands import (
    REQUEST_TYPES,
    AddGhost,
    ClearGhosts,
    GetStats,
    LoopStatus,
    NoteMasterRaw,
    Pause,
    PlayScenario,
    ReapFailedRecording,
    ReleaseOperator,
    RemoveGhost,
    Request,
    Reset,
    Resume,
    SetEps,
    SetEpsSource,
    SetGains,
    SetSlipNoise,
    SetTarget,
    SetVy,
    StartRecording,
    StopLoop,
    StopRecording,
    StopScenario,
)
from mmteleop.runtime.wire import decode, encode

SAMPLES: dict[type[Request], Request] = {
    SetTarget: SetTarget(np.array([1.0, 0.5, 0.8]), np.array([1.0, 0.0, 0.0, 0.0])),
    SetEps: SetEps(0.4), SetEpsSource: SetEpsSource("reach"),
    SetSlipNoise: SetSlipNoise(0.01), SetVy: SetVy(-0.1), SetGains: SetGains(kp=2.0),
    Pause: Pause(), Resume: Resume(), Reset: Reset(), ReleaseOperator: ReleaseOperator(),
    PlayScenario: PlayScenario(), StopScenario: StopScenario(),
    StartRecording: StartRecording(Path("/tmp/x.mcap"), {"who": "test"}),
    StopRecording: StopRecording(), ReapFailedRecording: ReapFailedRecording(),
    NoteMasterRaw: NoteMasterRaw("gamepad", "pad 1", (0.5, -0.25), (1.0,), ("w",)),
    GetStats: GetStats(), AddGhost: AddGhost("unweighted"), RemoveGhost: RemoveGhost("x"),
    ClearGhosts: ClearGhosts(), StopLoop: StopLoop(),
}


def test_every_request_is_listed_exported_and_crosses_the_exchange_as_itself() -> None:
    # A request class that is not in REQUEST_TYPES could not reach a loop in its own
    # process: the wire would refuse it.
    assert set(Request.__subclasses__()) == set(REQUEST_TYPES) == set(SAMPLES)
    for cls, request in SAMPLES.items():
        if cls is not StopLoop:
            assert getattr(runtime, cls.__name__) is cls
        back = decode(encode(request))
        assert type(back) is cls
        for f in dataclasses.fields(request):
            want, got = getattr(request, f.name), getattr(back, f.name)
            if isinstance(want, np.ndarray):
                np.testing.assert_array_equal(got, want)
            else:
                assert got == want, (cls.__name__, f.name)


def test_each_request_applies_what_its_setter_applies() -> None:
    loop, ref = ControlLoop(rate=200.0), ControlLoop(rate=200.0)
    assert loop.call(SetEps(1.7)) == ref.inputs.set_eps(1.7) == 1.0  # clamped
    assert loop.call(SetGains(kp=3.0)) == ref.inputs.set_gains(3.0)
    loop.step_once()  # the gains take effect at the next step
    assert loop.status().gains.kp == 3.0
    assert loop.call(SetVy(9.0)) == ref.inputs.set_v_y(9.0) == loop.status().limits.v_y_max
    assert loop.call(SetSlipNoise(-1.0)) == 0.0
    assert loop.call(SetEpsSource("reach")) == "reach"
    p = loop.latest.p_world_ee + np.array([0.05, 0.0, 0.0])
    p_applied, q_applied = loop.call(SetTarget(p))
    p_ref, q_ref = ref.inputs.set_target(p)
    np.testing.assert_array_equal(p_applied, p_ref)
    np.testing.assert_array_equal(q_applied, q_ref)
    status = loop.status()
    np.testing.assert_array_equal(status.command.p_world_target, p_applied)
    assert (status.command.eps, status.command.v_y, status.eps_source) == (
        1.0, loop.status().limits.v_y_max, "reach")
    loop.call(Pause())
    assert loop.status().paused
    loop.call(Resume())
    assert not loop.status().paused
    loop.call(PlayScenario())
    assert loop.status().scenario_active
    loop.call(StopScenario())
    loop.step_once()
    assert not loop.status().scenario_active


@pytest.mark.parametrize("bad", [float("nan"), "x", None, [1, 2]])
def test_a_refused_value_raises_what_the_setter_raises_and_keeps_the_value(bad: Any) -> None:
    loop = ControlLoop(rate=200.0)
    loop.call(SetEps(0.3))
    with pytest.raises(InputError):
        loop.call(SetEps(bad))
    fut = loop.submit(SetEps(bad))  # the future holds the refusal: submit never raises
    assert isinstance(fut.exception(), InputError)
    assert loop.status().command.eps == 0.3


def test_something_that_is_not_a_request_is_refused_by_both_loops() -> None:
    loop = ControlLoop(rate=200.0)
    assert isinstance(loop.submit("set_eps").exception(), TypeError)  # type: ignore[arg-type]
    with pytest.raises(Exception, match="process of its own"):
        loop.call(StopLoop())


def test_a_recording_started_by_request_records_from_the_next_step(tmp_path: Path) -> None:
    loop = ControlLoop(rate=200.0)
    for _ in range(3):
        loop.step_once()
    path = loop.call(StartRecording(tmp_path / "r.mcap", {"who": "test"}))
    assert path == tmp_path / "r.mcap"
    assert loop.status().recording and loop.status().recording_from == 3
    for _ in range(5):
        loop.step_once()
    final = loop.call(StopRecording())
    assert final.n_written == 5 and not loop.status().recording
    from mmteleop.io.recording import read_recording

    rec = read_recording(path)
    assert rec.metadata["who"] == "test" and rec.metadata["loop"]["rate"] == 200.0


def test_the_status_is_one_value_that_crosses_the_exchange() -> None:
    loop = ControlLoop(rate=200.0)
    loop.call(SetEps(0.6))
    loop.call(SetSlipNoise(0.02))
    status = loop.status()
    assert isinstance(status, LoopStatus)
    back = decode(encode(status))
    assert isinstance(back, LoopStatus)
    assert encode(back) == encode(status)
    assert (back.command.eps, back.slip_noise, back.rate, back.decimation) == (
        0.6, 0.02, 200.0, loop.decimation)
