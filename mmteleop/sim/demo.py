"""``demo``: generated demonstrations to random reachable poses, on any robot.

Episode ``i`` of seed ``S`` draws from ``numpy.random.default_rng([S, i])`` (so one
episode can be re-run alone, and the episodes do not depend on how many are asked):

* **the final eps** ``eps_end``: uniform in the last hand-over interval of the robot's
  ``k`` sections from its local ``end_from`` (0.4) on, ``[1 - 0.6 / (k - 1), 1]``
  (:func:`eps_end_range`: [0.4, 1] for the embedded robot, [0.7, 1] for TIAGo and PR2):
  the tool's section (the only one that turns the tool freely) is active at the end;
  1 for the ``reach`` source (which holds 1 within its ``r_arm``).
* **the goal pose**: the operating frame's pose at a random configuration that differs
  from home only in the inputs ``eps_end`` leaves active (activation ``>= active``,
  0.2): the base (if active) moved from home by a distance uniform in ``[0,
  base_radius]`` in a uniform direction and turned by a yaw uniform in ``±base_yaw``;
  each active section joint uniform in the middle ``joint_fraction`` of its range (a
  continuous joint: home ``± 1.5 rad``), the others at home. So the sections active
  at the end can reach it. Goals below ``min_height`` (and for ``reach`` beyond
  ``r_arm`` less its play from the base) are drawn again (at most 200 times).
* **the target's path**: from the tool's home pose to the goal over ``ramp`` seconds
  (a minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` of the position, the same
  fraction of a slerp of the orientation), then held: no step in the target, so the
  actions do not jump.
* **eps**: one of :data:`EPS_SOURCES`, uniform: ``schedule`` (piecewise-constant
  values uniform in [0, 1], each held 1-3 s, until ``duration - settle`` (settle 4 s, at
  most half the episode); then ``eps_end`` to the end; rate-limited like every policy:
  :class:`~mmteleop.control.policies.ScriptedEps`), ``reach`` (from the distance to the
  target) or ``manipulability`` (from the arm's manipulability, below a base value
  ``eps_end`` held for the episode).
* **the outcome**: ``success`` if at the end ``|e_p| <= tolerance_p`` and ``|e_v| <=
  tolerance_o``, else ``failed`` (a joint limit in the way, an orientation still
  converging).

Velocity limits (the robot's own) are on. docs/lerobot.md documents the same.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mmteleop.control.policies import EpsPolicy, ReachParams, ScriptedEps, make_eps_policy
from mmteleop.quaternion import quat_from_matrix
from mmteleop.sections import SectionWeighting
from mmteleop.sim.simulation import Command, Simulation
from mmteleop.state import StepState

__all__ = ["EPS_SOURCES", "DemoEpisode", "DemoParams", "demo_episode", "eps_end_range",
           "run_demo_episode"]

EPS_SOURCES = ("schedule", "reach", "manipulability")


@dataclass(frozen=True)
class DemoParams:
    """The distribution of generated episodes (see the module doc).

    Attributes:
        duration: Length of an episode [s].
        ramp: Time the target takes from the home pose to the goal [s].
        base_radius: Largest base displacement of a goal configuration [m].
        base_yaw: Largest base turn of a goal configuration [rad].
        joint_fraction: The middle fraction of each joint's range drawn from.
        min_height: Lowest goal height [m].
        tolerance_p: Largest final position error of a success [m].
        tolerance_o: Largest final orientation error ``|e_v|`` of a success.
        end_from: Where in the last hand-over interval the final ``eps`` may start
            (local ``t`` of :mod:`mmteleop.sections`, in [0, 1]).
        active: Least activation at the final ``eps`` of an input the goal varies.
        settle: Time the ``schedule`` source holds its final value, at least [s].
    """

    duration: float = 8.0
    ramp: float = 2.5
    base_radius: float = 0.8
    base_yaw: float = 0.8
    joint_fraction: float = 0.6
    min_height: float = 0.15
    tolerance_p: float = 0.02
    tolerance_o: float = 0.05
    end_from: float = 0.4
    active: float = 0.2
    settle: float = 4.0


@dataclass(frozen=True)
class DemoEpisode:
    """One generated episode.

    Attributes:
        seed: The collection's seed.
        index: The episode's number.
        p_goal: Goal position [m], shape (3,).
        q_goal: Goal orientation wxyz, shape (4,).
        eps_source: One of :data:`EPS_SOURCES`.
        schedule: ``(t_start [s], eps)`` of the ``schedule`` source (empty otherwise).
        eps_base: The ``manipulability`` source's base value (the command's ``eps``).
    """

    seed: int
    index: int
    p_goal: tuple[float, float, float]
    q_goal: tuple[float, float, float, float]
    eps_source: str
    schedule: tuple[tuple[float, float], ...] = ()
    eps_base: float = 1.0

    def describe(self) -> dict[str, object]:
        """JSON-ready details for the recording's metadata."""
        return {"generator": "demo", "seed": self.seed, "index": self.index,
                "p_goal": list(self.p_goal), "q_goal": list(self.q_goal),
                "eps_source": self.eps_source, "eps_base": self.eps_base,
                "schedule": [list(s) for s in self.schedule]}


def eps_end_range(k: int, params: DemoParams) -> tuple[float, float]:
    """The ``eps`` an episode of a robot of ``k`` sections ends at is drawn from: the
    last hand-over interval of the sequential rule from its local ``end_from`` on (the
    tool's section active: the only one that turns the tool freely), to 1."""
    span = 1.0 / max(1, k - 1)
    return 1.0 - (1.0 - params.end_from) * span, 1.0


def _goal(sim: Simulation, rng: np.random.Generator, params: DemoParams, eps_end: float,
          reach: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """The tool's pose at a random configuration that differs from home only in what
    ``eps_end`` leaves active (an input of activation >= ``params.active``), at most
    ``reach`` [m] from the base's home position horizontally."""
    m = sim.model
    home = sim.q0
    x0, y0, phi0 = m.base_pose(home)
    centre = m.joint_positions(home)
    active = SectionWeighting.for_description(sim.description).inputs(eps_end)
    moves = active >= params.active
    base_moves = bool(m.n_base and moves[:m.n_base].any())
    joint_moves = moves[m.n_base:]
    bounded = np.isfinite(m.joint_lower) & np.isfinite(m.joint_upper)
    lo, hi = np.where(bounded, m.joint_lower, 0.0), np.where(bounded, m.joint_upper, 0.0)
    half = np.where(bounded, 0.5 * params.joint_fraction * (hi - lo), 1.5)
    mid = np.where(bounded, 0.5 * (hi + lo), centre)
    for _ in range(200):
        r = params.base_radius * math.sqrt(rng.uniform())
        a = rng.uniform(-math.pi, math.pi)
        yaw = rng.uniform(-params.base_yaw, params.base_yaw)
        joints = np.where(joint_moves, rng.uniform(mid - half, mid + half), centre)
        q = m.with_joint_positions(home, joints)
        if base_moves:
            m.set_base_pose(q, x0 + r * math.cos(a), y0 + r * math.sin(a), phi0 + yaw)
        p, R = m.ee_pose(q)
        if p[2] >= params.min_height and math.hypot(p[0] - x0, p[1] - y0) <= reach:
            return np.array(p, dtype=float), quat_from_matrix(R)
    raise RuntimeError(f"no goal above {params.min_height} m (within {reach:g} m) in 200 "
                       "draws")


def demo_episode(sim: Simulation, seed: int, index: int,
                 params: DemoParams | None = None) -> DemoEpisode:
    """Draw episode ``index`` of ``seed`` for ``sim``'s robot (see the module doc)."""
    params = params or DemoParams()
    rng = np.random.default_rng([seed, index])
    source = EPS_SOURCES[int(rng.integers(len(EPS_SOURCES)))]
    lo, hi = eps_end_range(len(sim.description.all_sections), params)
    eps_end = round(float(rng.uniform(lo, hi)), 3) if source != "reach" else 1.0
    schedule: list[tuple[float, float]] = []
    if source == "schedule":
        last = max(0.0, params.duration - min(params.settle, params.duration / 2))
        t = 0.0
        while t < last:
            schedule.append((round(t, 3), round(float(rng.uniform()), 3)))
            t += float(rng.uniform(1.0, 3.0))
        schedule.append((round(min(t, last), 3), eps_end))
    base = eps_end if source == "manipulability" else 1.0
    # the reach policy holds eps at 1 only within r_arm (less its play) of O_r
    radii = ReachParams.around(sim.home_reach)
    reach = radii.r_arm - radii.hysteresis if source == "reach" else math.inf
    p, q = _goal(sim, rng, params, eps_end, reach)
    return DemoEpisode(seed, index, tuple(float(v) for v in p),  # type: ignore[arg-type]
                       tuple(float(v) for v in q), source,  # type: ignore[arg-type]
                       tuple(schedule), base)


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + s * (q1 - q0)
    else:
        w = math.acos(d)
        q = (math.sin((1 - s) * w) * q0 + math.sin(s * w) * q1) / math.sin(w)
    return q / np.linalg.norm(q)


def _policy(sim: Simulation, episode: DemoEpisode) -> EpsPolicy:
    if episode.eps_source == "schedule":
        starts = [t for t, _ in episode.schedule]
        values = [e for _, e in episode.schedule]

        def eps_at(t: float) -> float:
            return values[max(0, int(np.searchsorted(starts, t, side="right")) - 1)]

        return ScriptedEps(eps_at)
    policy = make_eps_policy(episode.eps_source, home_reach=sim.home_reach)
    assert policy is not None
    return policy


def run_demo_episode(sim: Simulation, episode: DemoEpisode, dt: float = 0.001,
                     params: DemoParams | None = None,
                     on_step: Callable[[StepState], None] | None = None,
                     ) -> tuple[list[StepState], bool]:
    """Run ``episode`` from home with its eps source and the robot's velocity limits.

    Returns:
        One state per step (``t = 0 .. duration``) and whether it ended a success.
    """
    params = params or DemoParams()
    sim.reset()
    sim.set_velocity_limits(True)
    sim.set_eps_policy(_policy(sim, episode), eps0=1.0 if episode.eps_source != "schedule"
                       else episode.schedule[0][1])
    p0, q0 = sim.ee_pose()
    goal_p, goal_q = np.array(episode.p_goal), np.array(episode.q_goal)
    n_steps = math.floor(params.duration / dt + 1e-9) + 1
    states: list[StepState] = []
    for k in range(n_steps):
        tau = min(1.0, k * dt / params.ramp)
        s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
        command = Command(p_world_target=p0 + s * (goal_p - p0),
                          q_world_target=_slerp(q0, goal_q, s), eps=episode.eps_base,
                          eps_source="demo")
        state = sim.step(dt, command)
        states.append(state)
        if on_step is not None:
            on_step(state)
    last = states[-1]
    ok = (float(np.linalg.norm(last.e_p)) <= params.tolerance_p
          and float(np.linalg.norm(last.e_o)) <= params.tolerance_o)
    return states, ok
