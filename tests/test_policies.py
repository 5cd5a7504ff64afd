"""Where eps comes from: manual, scripted, reach- and manipulability-driven policies."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.control.controller import WeightedController
from mmteleop.control.policies import (
    DEFAULT_MAX_RATE,
    ManipulabilityEps,
    ManipulabilityParams,
    ManualEps,
    PolicyContext,
    ReachEps,
    ReachParams,
    ScriptedEps,
    horizontal_reach,
)
from mmteleop.model import MobileManipulator
from mmteleop.sim.scenario import SCENARIOS, auto_reach_scenario, paper_scenario, run_scenario
from mmteleop.sim.simulation import Command, Simulation, home_configuration

DT = 0.001


@pytest.fixture(scope="module")
def mm() -> MobileManipulator:
    return MobileManipulator()


def context(mm: MobileManipulator, q: np.ndarray | None = None,
            target: tuple[float, float, float] = (0.6, 0.0, 0.6),
            eps_command: float = 0.0) -> PolicyContext:
    q = home_configuration() if q is None else q
    return PolicyContext(q=q, p_world_target=np.array(target), kin=mm.kinematics(q),
                         eps_command=eps_command)


def test_manual_is_rate_limited(mm: MobileManipulator) -> None:
    ctx = context(mm)
    policy = ManualEps(0.0)
    policy.set(1.0)
    values = [policy.update(k * DT, DT, ctx) for k in range(600)]
    steps = np.diff([0.0, *values])
    assert np.all(np.abs(steps) <= DEFAULT_MAX_RATE * DT + 1e-12)
    assert values[0] == pytest.approx(DEFAULT_MAX_RATE * DT)
    assert values[499] == pytest.approx(1.0) and values[-1] == 1.0
    policy.set(-3.0)  # clamped
    assert policy.value == 0.0
    with pytest.raises(ValueError):
        ManualEps(max_rate=0.0)


def test_scripted_follows_the_paper_timeline_smoothly(mm: MobileManipulator) -> None:
    ctx = context(mm)
    scenario = paper_scenario()
    policy = ScriptedEps.from_scenario(scenario, max_rate=2.0)
    ts = np.arange(0.0, 30.0, DT)
    values = np.array([policy.update(t, DT, ctx) for t in ts])
    assert np.max(np.abs(np.diff(values))) <= 2.0 * DT + 1e-12
    for t, eps in ((4.9, 0.0), (9.9, 1.0), (12.2, 0.0), (19.9, 0.6), (29.9, 0.4)):
        assert values[int(round(t / DT))] == pytest.approx(eps)
    # half a second after the 0 -> 1 switch at t = 5 it has arrived
    assert values[int(round(5.2 / DT))] == pytest.approx(0.4, abs=2 * DT * 2)


def test_reach_far_is_platform_near_is_arm(mm: MobileManipulator) -> None:
    p = ReachParams()
    policy = ReachEps(max_rate=np.inf)
    assert policy.eps_of_distance(p.r_arm - 0.1) == 1.0
    assert policy.eps_of_distance(p.r_platform + 0.1) == 0.0
    rs = np.linspace(p.r_arm, p.r_platform, 200)
    eps = np.array([policy.eps_of_distance(r) for r in rs])
    assert np.all(np.diff(eps) <= 0.0) and eps[0] == 1.0 and eps[-1] == 0.0
    # from the context: the horizontal distance from O_r = q[:2]
    q = home_configuration()
    q[:2] = (1.0, -2.0)
    ctx = context(mm, q, target=(1.3, -2.4, 5.0))
    assert horizontal_reach(q, ctx.p_world_target) == pytest.approx(0.5)
    assert policy.update(0.0, DT, ctx) == 1.0
    policy.reset(0.3)
    assert policy.update(0.0, DT, context(mm, q, target=(4.0, -2.0, 0.5))) == 0.0


def test_reach_hysteresis_does_not_chatter(mm: MobileManipulator) -> None:
    p = ReachParams(hysteresis=0.03)
    policy = ReachEps(p, max_rate=np.inf)
    r_mid = 0.5 * (p.r_arm + p.r_platform)
    q = home_configuration()
    q[:2] = 0.0
    # approach the middle of the band, then jitter by +-2.5 cm (less than the play)
    for r in np.linspace(1.5, r_mid, 100):
        policy.update(0.0, DT, context(mm, q, target=(r, 0.0, 0.5)))
    jitter = 0.025 * np.sin(2 * np.pi * np.arange(500) / 20)
    values = np.array([policy.update(0.0, DT, context(mm, q, target=(r_mid + j, 0.0, 0.5)))
                       for j in jitter])
    # after the first swing down the play absorbs the jitter: eps stands still
    assert np.all(values[20:] == values[20])
    assert 0.0 < values[20] < 1.0
    # without play the same jitter moves eps at every step
    plain = ReachEps(ReachParams(hysteresis=0.0), max_rate=np.inf)
    values = np.array([plain.update(0.0, DT, context(mm, q, target=(r_mid + j, 0.0, 0.5)))
                       for j in jitter])
    assert np.ptp(values[20:]) > 0.05


@pytest.fixture(scope="module")
def stretched() -> np.ndarray:
    """The arm stretched towards an unreachable target far above (platform frozen).

    Plain eq. 17 (no singularity damping, which would stop the arm a little short).
    """
    sim = Simulation(controller=WeightedController())
    p, quat = sim.ee_pose()
    cmd = Command(p_world_target=np.array([0.3, 0.0, 5.0]), q_world_target=quat, eps=1.0)
    for _ in range(3000):
        sim.step(0.002, cmd)
    return sim.q.copy()


def test_manipulability_moves_eps_to_the_platform_near_a_singularity(
        mm: MobileManipulator, stretched: np.ndarray) -> None:
    policy = ManipulabilityEps(max_rate=np.inf)
    home = context(mm, eps_command=0.8)
    assert policy.update(0.0, DT, home) == pytest.approx(0.8)  # w(home) = 0.044 > w_ok
    assert policy.last_w == pytest.approx(0.0441, abs=1e-3)
    assert policy.update(0.0, DT, context(mm, stretched, eps_command=0.8)) == 0.0
    assert policy.last_w is not None and policy.last_w < ManipulabilityParams().w_min
    # on the way from home to the stretched arm eps falls monotonically with w
    wrapped = ManipulabilityEps(base=ManualEps(1.0, max_rate=np.inf), max_rate=np.inf)
    pairs = []
    for t in np.linspace(0.0, 1.0, 40):
        q = home_configuration() + t * (stretched - home_configuration())
        eps = wrapped.update(0.0, DT, context(mm, q))
        assert wrapped.last_w is not None
        pairs.append((wrapped.last_w, eps))
    pairs.sort()
    eps_sorted = [e for _, e in pairs]
    assert np.all(np.diff(eps_sorted) >= -1e-12)
    assert eps_sorted[0] == 0.0 and eps_sorted[-1] == 1.0


def test_manipulability_hands_a_far_target_to_the_platform() -> None:
    """Arm asked to reach 3 m away: as it stretches eps drops and the platform drives."""
    sim = Simulation(eps_policy=ManipulabilityEps(base=ManualEps(1.0)))
    sim.set_eps_policy(sim.eps_policy, eps0=1.0)
    p, quat = sim.ee_pose()
    cmd = Command(p_world_target=p + np.array([3.0, 0.0, 0.0]), q_world_target=quat)
    states = [sim.step(0.002, cmd) for _ in range(5000)]
    eps = np.array([s.eps for s in states])
    assert eps[0] == pytest.approx(1.0) and eps.min() < 0.5
    assert max(s.v_x for s in states) > 0.3
    assert np.linalg.norm(states[-1].e_p) < 5e-3
    assert {s.eps_source for s in states} == {"manipulability"}


def test_switching_policy_starts_from_the_current_eps() -> None:
    sim = Simulation()
    p, quat = sim.ee_pose()
    manual = ManualEps(0.0)
    sim.set_eps_policy(manual)
    manual.set(0.8)
    far = Command(p_world_target=p + np.array([2.0, 0.0, 0.0]), q_world_target=quat)
    for _ in range(500):
        state = sim.step(DT, far)
    assert state.eps == pytest.approx(0.8) and state.eps_source == "manual"
    sim.set_eps_policy(ReachEps())  # the target is far: it wants 0
    states = [sim.step(DT, far) for _ in range(600)]
    eps = np.array([0.8] + [s.eps for s in states])
    assert np.max(np.abs(np.diff(eps))) <= DEFAULT_MAX_RATE * DT + 1e-12
    assert states[0].eps_source == "reach" and eps[-1] == 0.0
    sim.set_eps_policy(None)
    assert sim.step(DT, far).eps_source == "manual"


def test_auto_reach_scenario() -> None:
    """Only ReachEps sets eps: platform for far targets, arm near; every target is reached."""
    assert SCENARIOS["auto-reach"] is auto_reach_scenario
    scenario = auto_reach_scenario()
    states = run_scenario(scenario, dt=DT)
    t = np.array([s.t for s in states])
    eps = np.array([s.eps for s in states])
    e_p = np.linalg.norm([s.e_p for s in states], axis=1)
    eta = np.array([[s.v_x, s.omega, *s.dq] for s in states])
    assert {s.eps_source for s in states} == {"reach"}
    assert np.max(np.abs(np.diff(eps))) <= DEFAULT_MAX_RATE * DT + 1e-12
    for k in range(4):  # every target reached before the next one
        assert e_p[int(round((10.0 * k + 9.99) / DT))] < 5e-3, k
    far = (t >= 10.5) & (t < 11.5)  # second target, 2.8 m away: the platform drives
    assert eps[far].max() < 0.05 and np.abs(eta[far, 0]).max() > 0.5
    near = (t >= 5.0) & (t < 10.0)
    assert eps[near].min() > 0.99
    assert np.abs(eta).max() <= 2.0 + 1e-9  # velocity limits on
    # eps changes (rate-limited) never make the inputs jump: away from the target
    # switches, eta changes by little from one step to the next. (0.12 at most: where
    # the platform is held at its limit the arm keeps its share at full speed, and it
    # hands it back within ~10 ms as eps reaches 0 at its top rate; uniform scaling,
    # which slowed every input by c ~ 0.19 there, gave 0.07.)
    switch = np.zeros(len(t), dtype=bool)
    for k in range(1, 4):
        switch |= np.abs(t - 10.0 * k) < 0.05
    jumps = np.abs(np.diff(eta, axis=0)).max(axis=1)[~switch[1:]]
    print(f"auto-reach: max |delta eta| per step away from target switches {jumps.max():.4f}")
    assert jumps.max() < 0.15
