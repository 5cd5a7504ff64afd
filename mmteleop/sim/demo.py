"""``demo``: generated demonstrations to random reachable poses, on any robot.

Episode ``i`` of seed ``S`` draws from ``numpy.random.default_rng([S, i])`` (so one
episode can be re-run alone, and the episodes do not depend on how many are asked):

* **the goal pose**: the operating frame's pose at a random configuration of the
  robot: the base moved from home by a distance uniform in ``[0, base_radius]`` in a
  uniform direction and turned by a yaw uniform in ``±base_yaw``; each section joint
  uniform in the middle ``joint_fraction`` of its range (a continuous joint: home
  ``± 1.5 rad``). A pose of a configuration is reachable by construction, and its
  orientation is as varied as the joints make it. Goals below ``min_height`` are
  drawn again (at most 200 times).
* **the target's path**: from the tool's home pose to the goal over ``ramp`` seconds
  (a minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` of the position, the same
  fraction of a slerp of the orientation), then held: no step in the target, so the
  actions do not jump.
* **eps**: one of :data:`EPS_SOURCES`, uniform: ``schedule`` (piecewise-constant
  values uniform in [0, 1], each held 1-3 s, rate-limited like every policy:
  :class:`~mmteleop.control.policies.ScriptedEps`), ``reach`` (from the distance to the
  target) or ``manipulability`` (from the arm's manipulability, below a base value
  uniform in [0.5, 1] held for the episode).
* **the outcome**: ``success`` if at the end ``|e_p| <= tolerance_p`` and ``|e_v| <=
  tolerance_o``, else ``failed`` (an eps schedule that leaves the arm still, a
  joint limit in the way).

Velocity limits (the robot's own) are on. docs/lerobot.md documents the same.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mmteleop.control.policies import EpsPolicy, ScriptedEps, make_eps_policy
from mmteleop.quaternion import quat_from_matrix
from mmteleop.sim.simulation import Command, Simulation
from mmteleop.state import StepState

__all__ = ["EPS_SOURCES", "DemoEpisode", "DemoParams", "demo_episode", "run_demo_episode"]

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
    """

    duration: float = 8.0
    ramp: float = 2.5
    base_radius: float = 0.8
    base_yaw: float = 0.8
    joint_fraction: float = 0.6
    min_height: float = 0.15
    tolerance_p: float = 0.02
    tolerance_o: float = 0.05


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


def _goal(sim: Simulation, rng: np.random.Generator, params: DemoParams
          ) -> tuple[np.ndarray, np.ndarray]:
    m = sim.model
    home = sim.q0
    x0, y0, phi0 = m.base_pose(home)
    centre = m.joint_positions(home)
    bounded = np.isfinite(m.joint_lower) & np.isfinite(m.joint_upper)
    lo, hi = np.where(bounded, m.joint_lower, 0.0), np.where(bounded, m.joint_upper, 0.0)
    half = np.where(bounded, 0.5 * params.joint_fraction * (hi - lo), 1.5)
    mid = np.where(bounded, 0.5 * (hi + lo), centre)
    for _ in range(200):
        r = params.base_radius * math.sqrt(rng.uniform())
        a = rng.uniform(-math.pi, math.pi)
        q = m.with_joint_positions(home, rng.uniform(mid - half, mid + half))
        m.set_base_pose(q, x0 + r * math.cos(a), y0 + r * math.sin(a),
                        phi0 + rng.uniform(-params.base_yaw, params.base_yaw))
        p, R = m.ee_pose(q)
        if p[2] >= params.min_height:
            return np.array(p, dtype=float), quat_from_matrix(R)
    raise RuntimeError(f"no goal above {params.min_height} m in 200 draws")


def demo_episode(sim: Simulation, seed: int, index: int,
                 params: DemoParams | None = None) -> DemoEpisode:
    """Draw episode ``index`` of ``seed`` for ``sim``'s robot (see the module doc)."""
    params = params or DemoParams()
    rng = np.random.default_rng([seed, index])
    p, q = _goal(sim, rng, params)
    source = EPS_SOURCES[int(rng.integers(len(EPS_SOURCES)))]
    schedule: list[tuple[float, float]] = []
    if source == "schedule":
        t = 0.0
        while t < params.duration:
            schedule.append((round(t, 3), round(float(rng.uniform()), 3)))
            t += float(rng.uniform(1.0, 3.0))
    base = round(float(rng.uniform(0.5, 1.0)), 3) if source == "manipulability" else 1.0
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
