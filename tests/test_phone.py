"""The phone as a master, without a browser (issue 27): its message, its attitude
(against SciPy's rotation of the W3C angles), and the integrator's absolute-relative
mapping (a clutch; junk never turns the target; another control re-anchors it)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mmteleop.exceptions import InputError
from mmteleop.runtime.attitude import heading, orientation_quat
from mmteleop.runtime.device_state import device_sample, parse_device_state
from mmteleop.runtime.input_map import InputMap
from mmteleop.runtime.master import MasterIntegrator, MasterSample

Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
EE = np.array([0.6, 0.0, 0.8])
Q0 = np.array([0.0, 1.0, 0.0, 0.0])  # a target pointing down


def _rot(q: np.ndarray) -> Rotation:
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def _w3c(alpha: float, beta: float, gamma: float) -> Rotation:
    return Rotation.from_euler("ZXY", [alpha, beta, gamma], degrees=True)


@pytest.mark.parametrize("angles", [(0, 0, 0), (30, 45, -20), (359, -170, 89), (90, 90, 0)])
def test_the_attitude_is_the_w3c_rotation(angles: tuple[float, float, float]) -> None:
    assert (_rot(orientation_quat(*angles)) * _w3c(*angles).inv()).magnitude() < 1e-9


def test_heading_is_where_the_top_points_or_the_back_when_upright() -> None:
    assert np.isclose(heading(orientation_quat(0, 0, 0)), np.pi / 2)  # flat: top north
    assert np.isclose(heading(orientation_quat(90, 0, 0)), np.pi)  # turned left: west
    # Upright (beta 90): the top points up, the back (-z) north.
    assert np.isclose(heading(orientation_quat(0, 90, 0)), np.pi / 2)


def _step(mi: MasterIntegrator, t: float, angles: tuple[float, ...] | None,
          deadman: bool = True, target: np.ndarray = Q0, forward: tuple = (1, 0, 0)) -> Any:
    att = None if angles is None else tuple(orientation_quat(*angles))
    return mi.step(MasterSample(deadman=deadman, attitude=att), t, target=(EE, target),
                   ee_position=EE, eps_now=0.5, forward=forward)


def test_absolute_relative_mapping_and_the_clutch() -> None:
    mi = MasterIntegrator()
    assert _step(mi, 0.0, (20, 10, 0)) is None  # the press anchors, nothing to send
    # The phone's top points along its heading 20 + 90 deg; the view looks along +x:
    # M turns by -110 deg about z. The target turns by M (R R0^T) M^T.
    step = _step(mi, 0.1, (50, 30, 10))
    delta = _w3c(50, 30, 10) * _w3c(20, 10, 0).inv()
    m = Rotation.from_rotvec([0, 0, np.radians(-110.0)])
    assert ((_rot(step.q) * (m * delta * m.inv() * _rot(Q0)).inv()).magnitude()
            < 1e-9)
    # A pure turn about the vertical: the same turn about the world's vertical.
    step = _step(mi, 0.2, (80, 10, 0))
    assert (_rot(step.q) * (Rotation.from_rotvec([0, 0, np.radians(60)]) * _rot(Q0)).inv()
            ).magnitude() < 1e-9
    # Released, turned, pressed again: no jump (from the loop's target, held).
    held = step.q
    assert _step(mi, 0.3, (170, -40, 20), deadman=False) is None
    assert _step(mi, 0.4, (170, -40, 20), target=held) is None
    step = _step(mi, 0.5, (170, -40, 20), target=held)
    assert (_rot(step.q) * _rot(held).inv()).magnitude() < 1e-9


def test_junk_attitude_never_turns_the_target_and_another_control_reanchors() -> None:
    mi = MasterIntegrator()
    _step(mi, 0.0, (0, 0, 0))
    for t, junk in enumerate([(np.nan, 0, 0, 0), (0, 0, 0, 0), (5, 0, 0, 0)], start=1):
        step = mi.step(MasterSample(deadman=True, attitude=junk), 0.1 * t,  # type: ignore[arg-type]
                       target=(EE, Q0), ee_position=EE, eps_now=0.5)
        assert step is None or np.allclose(step.q, Q0)
    # The gizmo turned the target meanwhile: the phone carries on from there.
    turned = (_rot(Q0) * Rotation.from_rotvec([0.3, 0, 0])).as_quat()
    turned = np.array([turned[3], *turned[:3]])
    mi.resync(EE, turned)
    step = _step(mi, 1.0, (10, 0, 0))
    expect = Rotation.from_rotvec([0, 0, np.radians(10)]) * _rot(turned)
    assert (_rot(step.q) * expect.inv()).magnitude() < 1e-9


def test_the_phone_message() -> None:
    state = parse_device_state('{"p":{"d":1,"o":[10,20,30],"v":[0.5,-2,0],"e":0.3},'
                               '"k":[],"h":0}')
    device, sample = device_sample(state, InputMap())
    assert device == "phone" and sample.deadman and sample.eps == 0.3
    assert sample.linear == (0.5, -1.0, 0.0)  # clipped to [-1, 1]
    assert (_rot(np.array(sample.attitude)) * _w3c(10, 20, 30).inv()).magnitude() < 1e-9
    # Released: nothing drives, the phone stays the device shown.
    device, sample = device_sample(parse_device_state('{"p":{"d":0}}'), InputMap())
    assert device == "phone" and not sample.deadman
    # Hidden: nothing drives.
    _, sample = device_sample(parse_device_state('{"p":{"d":1},"h":1}'), InputMap())
    assert not sample.deadman
    for bad in ('{"p":5}', '{"p":{"o":[1,2]}}', '{"p":{"o":[1,2,"x"]}}',
                '{"p":{"v":[1,2,3,4]}}', '{"p":{"e":"a"}}', '{"p":{"o":[1,2,1e999]}}'):
        with pytest.raises(InputError, match="^device state: p"):
            parse_device_state(bad)
