"""Tests of the loop's inputs: validated setters, the request mailbox, the dead-man."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from mmteleop.runtime import ControlLoop, InputLimits, TargetLeash, validate_quaternion
from mmteleop.runtime.commands import (
    ReleaseOperator,
    SetEps,
    SetEpsSource,
    SetGains,
    SetSlipNoise,
    SetTarget,
    SetVy,
)
from mmteleop.sim.simulation import Simulation


def _far_target(loop: ControlLoop) -> np.ndarray:
    return loop.latest.p_world_ee + np.array([0.5, 0.3, -0.1])


def test_setters_validate_clamp_and_return_applied_values() -> None:
    # A leash longer than the box, so that the box's clamp shows (the leash: test_leash).
    loop = ControlLoop(Simulation(), limits=InputLimits(v_y_max=0.5, gain_max=10.0,
                                                        leash=TargetLeash(radius=1e3)))
    assert loop.call(SetEps(1.7)) == 1.0
    assert loop.call(SetEps(-3)) == 0.0
    assert loop.call(SetEps(0.25)) == 0.25
    with pytest.raises(ValueError):
        loop.call(SetEps(float("nan")))
    with pytest.raises(ValueError):
        loop.call(SetEps("abc"))
    assert loop.status().command.eps == 0.25  # previous value kept after the rejected ones

    assert loop.call(SetVy(3.0)) == 0.5
    with pytest.raises(ValueError):
        loop.call(SetVy(float("inf")))

    p, q = loop.call(SetTarget([100.0, -100.0, 5.0], [2.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(p, [25.0, -25.0, 2.0])
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        loop.call(SetTarget([0.0, float("nan"), 0.0]))
    with pytest.raises(ValueError):
        loop.call(SetTarget([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError):
        loop.call(SetTarget([0.0, 0.0]))
    np.testing.assert_allclose(loop.status().command.p_world_target, [25.0, -25.0, 2.0])
    # No position: the orientation alone (the page's roll/pitch/yaw boxes).
    half = np.sqrt(0.5)
    p, q = loop.call(SetTarget(None, [half, 0.0, 0.0, half]))
    np.testing.assert_allclose(p, [25.0, -25.0, 2.0])
    np.testing.assert_allclose(q, [half, 0.0, 0.0, half])
    with pytest.raises(ValueError):
        loop.call(SetTarget(None, [0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(loop.status().command.q_world_target, [half, 0.0, 0.0, half])

    assert loop.call(SetGains(kp=50.0)) == (10.0, loop.status().gains.ko)
    with pytest.raises(ValueError):
        loop.call(SetGains(ko=float("nan")))


def test_validate_quaternion_normalises() -> None:
    q = validate_quaternion([0.0, 0.0, 0.0, 3.0])
    np.testing.assert_allclose(q, [0.0, 0.0, 0.0, 1.0])


def test_input_handoff_from_another_thread_reaches_the_control_thread() -> None:
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.start()
    try:
        target = _far_target(loop)

        def gui() -> None:
            loop.call(SetEps(0.6))
            loop.call(SetTarget(target))
            loop.call(SetGains(kp=2.5, ko=1.0))

        th = threading.Thread(target=gui)
        th.start()
        th.join()
        assert loop.wait_steps(3)
        s = loop.latest
        assert s.eps == pytest.approx(0.6)
        np.testing.assert_allclose(s.p_world_target, target)
        assert loop.status().gains.kp == pytest.approx(2.5)
        assert loop.status().gains.ko == pytest.approx(1.0)
        assert np.linalg.norm(s.dq) > 0.0 or abs(s.v_x) > 0.0
    finally:
        loop.stop()
    assert not loop.running


def test_dead_man_zeroes_velocities_within_one_step() -> None:
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.call(SetEps(0.5))
    loop.call(SetTarget(_far_target(loop)))
    loop.call(SetVy(0.2))
    for _ in range(20):
        moving = loop.step_once()
    assert np.linalg.norm(moving.dq) > 1e-3 or abs(moving.v_x) > 1e-3
    loop.call(ReleaseOperator())
    held = loop.step_once()  # the very next step
    assert held.v_x == 0.0 and held.omega == 0.0 and held.v_y == 0.0
    np.testing.assert_allclose(held.dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(held.p_world_target, moving.p_world_ee, atol=0.05)
    np.testing.assert_allclose(loop.status().command.p_world_target, held.p_world_target)


def test_dead_man_while_running() -> None:
    loop = ControlLoop(Simulation(), rate=200.0)
    loop.call(SetEps(0.5))
    loop.call(SetTarget(_far_target(loop)))
    loop.start()
    try:
        assert loop.wait_steps(20)
        rev = loop.status().command_revision
        loop.call(ReleaseOperator())
        # The request is consumed at the start of the next step; the one after that is
        # certainly one that started after the call.
        assert loop.wait_steps(2)
        s = loop.latest
        assert loop.status().command_revision > rev
    finally:
        loop.stop()
    assert s.v_x == 0.0 and s.omega == 0.0
    np.testing.assert_allclose(s.dq, 0.0, atol=1e-12)


def test_eps_source_switches_to_a_policy_and_back_without_a_jump() -> None:
    """Issue 4: an automatic eps source drives eps; back to manual keeps its value."""
    import pytest as _pytest

    from mmteleop.runtime import EPS_SOURCES, ControlLoop

    loop = ControlLoop(rate=200.0)
    try:
        assert loop.status().eps_source == "manual"
        assert set(EPS_SOURCES) >= {"reach", "manipulability"}
        loop.call(SetEps(0.0))
        p, _ = loop.sim.ee_pose()
        loop.call(SetTarget(p + np.array([0.05, 0.0, 0.0])))  # a near target: reach -> arm
        loop.call(SetEpsSource("reach"))
        states = [loop.step_once() for _ in range(200)]
        eps = np.array([s.eps for s in states])
        assert states[-1].eps_source == "reach"
        assert eps[-1] > 0.5  # moved towards the arm
        assert np.max(np.abs(np.diff(eps))) <= 2.0 * loop.dt + 1e-12  # rate-limited
        live = float(eps[-1])
        loop.call(SetEpsSource("manual"))
        after = loop.step_once()
        assert after.eps_source == "manual"
        assert after.eps == _pytest.approx(live, abs=2.0 * loop.dt + 1e-12)
        assert loop.status().command.eps == _pytest.approx(after.eps)
        with _pytest.raises(ValueError, match="unknown eps source"):
            loop.call(SetEpsSource("telepathy"))
    finally:
        loop.stop()


def test_random_walk_slip_and_the_dead_man_switches_it_off() -> None:
    """Issue 4: slip as a random walk in the app's loop; the dead-man stops it."""
    from mmteleop.runtime import ControlLoop

    loop = ControlLoop(rate=200.0)
    try:
        assert loop.status().slip_noise == 0.0
        assert loop.call(SetSlipNoise(5.0)) == loop.status().limits.slip_noise_max  # clamped
        assert loop.call(SetSlipNoise(0.1)) == 0.1
        with pytest.raises(ValueError):
            loop.call(SetSlipNoise(float("nan")))
        assert loop.status().slip_noise == 0.1
        v_y = np.array([loop.step_once().v_y for _ in range(200)])
        assert loop.status().command.v_y == 0.0  # the commanded slip is zero: the noise is extra
        assert np.std(v_y) > 1e-3 and np.all(np.isfinite(v_y))
        loop.call(ReleaseOperator())
        after = [loop.step_once() for _ in range(3)]
        assert loop.status().slip_noise == 0.0
        assert all(s.v_y == 0.0 for s in after)
        assert np.allclose([after[-1].v_x, after[-1].omega, *after[-1].dq], 0.0, atol=1e-9)
    finally:
        loop.stop()
