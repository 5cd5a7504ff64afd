"""Where ``eps`` comes from: manual, scripted or automatic policies (beyond the paper).

Section 2.4 of the paper leaves ``eps`` to the operator ("an additional degree of
freedom of the master") but notes it "can be calibrated considering several factors,
automatically". A policy turns the situation into ``eps`` once per control step:

* :class:`ManualEps`: the value set from outside (the operator's slider);
* :class:`ScriptedEps`: a timeline ``eps(t)``, e.g. a :class:`~mmteleop.sim.scenario.Scenario`'s;
* :class:`ReachEps`: from the horizontal distance between the arm base ``O_r`` and the
  target: far away -> 0 (the platform drives), within comfortable reach -> 1 (the arm
  works), a smoothstep between two radii, with play (backlash) hysteresis;
* :class:`ManipulabilityEps`: as Yoshikawa's manipulability of the arm drops towards a
  threshold, ``eps`` moves towards the platform.

Every policy rate-limits its output, ``|eps_k - eps_{k-1}| <= max_rate dt``, so that the
activations ``s(eps)`` and with them the commanded velocities stay continuous, and
:meth:`EpsPolicy.reset` starts a policy from the current ``eps`` so that switching
policy never makes ``eps`` jump.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from mmteleop.control.limits import manipulability, smoothstep
from mmteleop.weighting import clamp_eps

if TYPE_CHECKING:
    from mmteleop.model import EEKinematics


class _HasEps(Protocol):
    @property
    def eps(self) -> float: ...


class EpsTimeline(Protocol):
    """What :meth:`ScriptedEps.from_scenario` needs of a scenario: its segment at ``t``.

    :class:`~mmteleop.sim.scenario.Scenario` is one; a Protocol, so that the policies
    (control) do not import the scenarios (sim), which import them.
    """

    def segment_at(self, t: float) -> _HasEps: ...


DEFAULT_MAX_RATE = 2.0
"""Default largest ``|d eps / dt|`` of every policy [1/s]: 0 -> 1 in half a second."""


@dataclass(frozen=True)
class PolicyContext:
    """What a policy may look at to choose ``eps``.

    Attributes:
        q: Configuration (the embedded robot's ``[x, y, phi, q_1 .. q_8]``, eqs. 2-3).
        p_world_target: Desired operating-end position ``x_rd`` [m], shape (3,).
        kin: Pose and input-space Jacobians (``J_p``, ``J_o``) at ``q``.
        eps_command: The ``eps`` the operator or the timeline asks for (policies that
            follow a manual or scripted value may use it).
        n_base: Number of base inputs before the section joints in ``eta`` (the
            joints' columns of ``kin.J_p`` follow them).
        base: The base's pose ``(x, y, phi)``; None: ``q[:3]`` (the embedded robot).
    """

    q: np.ndarray
    p_world_target: np.ndarray
    kin: EEKinematics
    eps_command: float = 0.0
    n_base: int = 2
    base: tuple[float, float, float] | None = None

    @property
    def base_xy(self) -> tuple[float, float]:
        """The base's position ``O_r`` in the world frame [m] (``q[:2]`` if not given)."""
        if self.base is not None:
            return self.base[0], self.base[1]
        return float(self.q[0]), float(self.q[1])


class EpsPolicy(ABC):
    """A source of ``eps``: a raw value per step, rate-limited.

    Subclasses implement :meth:`target`; :meth:`update` moves the output towards it by
    at most ``max_rate * dt``.

    Args:
        max_rate: Largest ``|d eps / dt|`` [1/s], > 0 (``inf``: no limit).
        eps0: Initial output in [0, 1].
    """

    name: str = "policy"
    """Short name, recorded as ``StepState.eps_source``."""

    def __init__(self, max_rate: float = DEFAULT_MAX_RATE, eps0: float = 0.0) -> None:
        if not (max_rate > 0.0):  # also rejects NaN
            raise ValueError(f"max_rate must be > 0, got {max_rate!r}")
        self.max_rate = float(max_rate)
        self._eps = clamp_eps(eps0)

    @property
    def eps(self) -> float:
        """The last output."""
        return self._eps

    def reset(self, eps: float) -> None:
        """Continue from ``eps`` (the value in use when this policy takes over)."""
        self._eps = clamp_eps(eps)

    @abstractmethod
    def target(self, t: float, context: PolicyContext) -> float:
        """The ``eps`` this policy would like now, before rate limiting, in [0, 1]."""

    def update(self, t: float, dt: float, context: PolicyContext) -> float:
        """The ``eps`` for the step starting at ``t`` [s] of length ``dt`` [s].

        Returns:
            ``eps`` in [0, 1], within ``max_rate * dt`` of the previous output.
        """
        raw = clamp_eps(self.target(t, context))
        step = self.max_rate * max(0.0, float(dt))
        self._eps = min(1.0, max(0.0, self._eps + min(step, max(-step, raw - self._eps))))
        return self._eps


class ManualEps(EpsPolicy):
    """``eps`` set from outside (:meth:`set`), e.g. the operator's slider.

    Args:
        value: Initial set value (and output) in [0, 1].
        max_rate: Largest ``|d eps / dt|`` [1/s].
    """

    name = "manual"

    def __init__(self, value: float = 0.0, max_rate: float = DEFAULT_MAX_RATE) -> None:
        super().__init__(max_rate, value)
        self.value = clamp_eps(value)

    def set(self, value: float) -> None:
        """New set value; the output follows at the rate limit."""
        self.value = clamp_eps(value)

    def target(self, t: float, context: PolicyContext) -> float:
        """The set value."""
        return self.value


class ScriptedEps(EpsPolicy):
    """``eps`` from a timeline ``eps(t)`` (rate-limited, unlike a scenario's raw steps).

    Args:
        schedule: ``t`` [s] -> ``eps``.
        max_rate: Largest ``|d eps / dt|`` [1/s].
        eps0: Initial output; defaults to ``schedule(0)``.
    """

    name = "scripted"

    def __init__(
        self,
        schedule: Callable[[float], float],
        max_rate: float = DEFAULT_MAX_RATE,
        eps0: float | None = None,
    ) -> None:
        super().__init__(max_rate, schedule(0.0) if eps0 is None else eps0)
        self.schedule = schedule

    @classmethod
    def from_scenario(
        cls, scenario: EpsTimeline, max_rate: float = DEFAULT_MAX_RATE
    ) -> ScriptedEps:
        """Follow the ``eps`` of a scenario's segments."""
        return cls(lambda t: scenario.segment_at(t).eps, max_rate)

    def target(self, t: float, context: PolicyContext) -> float:
        """``schedule(t)``."""
        return float(self.schedule(t))


@dataclass(frozen=True)
class ReachParams:
    """Radii of :class:`ReachEps` [m], horizontal distances from ``O_r`` to the target.

    Attributes:
        r_arm: At or below this distance the target is within comfortable reach of
            the arm: ``eps = 1``. The default is above the 0.61 m at which the home
            posture holds the operating end, so the platform hands over to the arm
            once it has brought the target there.
        r_platform: At or beyond this distance only the platform drives: ``eps = 0``.
        hysteresis: Play of the distance [m]: the distance the policy uses follows
            the true one only once they differ by more than this, so that a target
            jittering by less than ``2 hysteresis`` never changes ``eps``.
    """

    r_arm: float = 0.75
    r_platform: float = 1.05
    hysteresis: float = 0.03

    @classmethod
    def around(cls, home_reach: float) -> ReachParams:
        """Radii for a robot whose tool is ``home_reach`` [m] from its base at home.

        ``r_arm`` is 0.14 m beyond the home reach (rounded to the centimetre),
        ``r_platform`` 0.30 m beyond ``r_arm``: the defaults for the embedded robot
        (home reach 0.61 m), 0.74 / 1.04 m for TIAGo, 0.75 / 1.05 m for PR2.
        """
        r_arm = round(float(home_reach) + 0.14, 2)
        return cls(r_arm=r_arm, r_platform=r_arm + 0.30)

    def __post_init__(self) -> None:
        values = (self.r_arm, self.r_platform, self.hysteresis)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("reach radii must be finite")
        if not (0.0 <= self.r_arm < self.r_platform) or self.hysteresis < 0.0:
            raise ValueError("need 0 <= r_arm < r_platform and hysteresis >= 0")


def horizontal_reach(q: np.ndarray, p_world_target: np.ndarray) -> float:
    """Horizontal distance from the arm base ``O_r = (q[0], q[1])`` to the target [m]."""
    return float(math.hypot(p_world_target[0] - q[0], p_world_target[1] - q[1]))


class ReachEps(EpsPolicy):
    """``eps`` from how far the target is from the arm base ``O_r`` (horizontally).

    With ``r`` the distance after the play hysteresis
    (``r_h <- clip(r_h, r - h, r + h)``),

    ``eps = 1 - smoothstep((r_h - r_arm) / (r_platform - r_arm))``:

    1 within ``r_arm``, 0 beyond ``r_platform``, C^1 in between.

    Args:
        params: Radii and hysteresis.
        max_rate: Largest ``|d eps / dt|`` [1/s].
        eps0: Initial output.
    """

    name = "reach"

    def __init__(
        self,
        params: ReachParams | None = None,
        max_rate: float = DEFAULT_MAX_RATE,
        eps0: float = 0.0,
    ) -> None:
        super().__init__(max_rate, eps0)
        self.params = params or ReachParams()
        self._r_held: float | None = None

    @property
    def distance(self) -> float | None:
        """The distance after hysteresis used last [m] (None before the first step)."""
        return self._r_held

    def reset(self, eps: float) -> None:
        """Continue from ``eps``; the hysteresis restarts from the next distance."""
        super().reset(eps)
        self._r_held = None

    def eps_of_distance(self, r: float) -> float:
        """The smoothstep map from a distance [m] to ``eps`` (no hysteresis)."""
        p = self.params
        return float(1.0 - smoothstep((r - p.r_arm) / (p.r_platform - p.r_arm)))

    def target(self, t: float, context: PolicyContext) -> float:
        """``1 - smoothstep`` of the held distance."""
        r = horizontal_reach(np.array(context.base_xy), context.p_world_target)
        h = self.params.hysteresis
        if self._r_held is None:
            self._r_held = r
        else:
            self._r_held = min(r + h, max(r - h, self._r_held))
        return self.eps_of_distance(self._r_held)


@dataclass(frozen=True)
class ManipulabilityParams:
    """Thresholds of :class:`ManipulabilityEps` on Yoshikawa's ``w`` [m^3].

    At the home posture ``w`` is about 0.044; over random arm postures its median is
    about 0.08 (5 % below 0.03); stretched towards a target out of reach it falls to
    about 0.002. The defaults start handing over to the platform well before the arm
    is stretched: asked to reach 3 m ahead with the base ``eps = 1``, the arm stops at
    ``w`` of about 0.024 with ``eps`` of about 0.39 and the platform carries it there
    (with ``w_ok = 0.02`` it would hover at ``eps`` of 0.999 and creep).

    Attributes:
        w_min: At or below this ``w`` the arm is considered singular: ``eps = 0``.
        w_ok: At or above this ``w`` the arm is comfortable: ``eps`` is the base value.
    """

    w_min: float = 0.015
    w_ok: float = 0.035

    def __post_init__(self) -> None:
        if not (math.isfinite(self.w_min) and math.isfinite(self.w_ok)):
            raise ValueError("manipulability thresholds must be finite")
        if not 0.0 <= self.w_min < self.w_ok:
            raise ValueError("need 0 <= w_min < w_ok")


class ManipulabilityEps(EpsPolicy):
    """``eps`` pulled towards the platform as the arm nears a singularity.

    ``eps = eps_base * smoothstep((w - w_min) / (w_ok - w_min))`` with
    ``w = sqrt(det(J_a J_a^T))``, ``J_a`` the section joints' columns of ``J_p``, and
    ``eps_base`` the output of a ``base`` policy (or the context's ``eps_command`` if None).

    Args:
        params: Thresholds on ``w``.
        base: The policy whose ``eps`` is reduced; None to use ``eps_command``.
        max_rate: Largest ``|d eps / dt|`` [1/s].
        eps0: Initial output.
    """

    name = "manipulability"

    def __init__(
        self,
        params: ManipulabilityParams | None = None,
        base: EpsPolicy | None = None,
        max_rate: float = DEFAULT_MAX_RATE,
        eps0: float = 0.0,
    ) -> None:
        super().__init__(max_rate, eps0)
        self.params = params or ManipulabilityParams()
        self.base = base
        self.last_w: float | None = None
        self._base_eps: float | None = None

    def reset(self, eps: float) -> None:
        """Continue from ``eps`` (the base policy too)."""
        super().reset(eps)
        if self.base is not None:
            self.base.reset(eps)

    def update(self, t: float, dt: float, context: PolicyContext) -> float:
        """Step the base policy, then this one (see :meth:`EpsPolicy.update`)."""
        self._base_eps = (
            context.eps_command if self.base is None else self.base.update(t, dt, context)
        )
        return super().update(t, dt, context)

    def target(self, t: float, context: PolicyContext) -> float:
        """The base ``eps`` times the smoothstep of the manipulability."""
        p = self.params
        w = manipulability(context.kin.J_p, context.n_base)
        self.last_w = w
        base = context.eps_command if self._base_eps is None else self._base_eps
        return float(clamp_eps(base) * smoothstep((w - p.w_min) / (p.w_ok - p.w_min)))


EPS_SOURCES = ("manual", "reach", "manipulability")
"""Where ``eps`` may come from: the operator, or an automatic policy of this module
(:class:`ReachEps`: distance to the target; :class:`ManipulabilityEps`: the arm's
manipulability)."""


def make_eps_policy(name: str, home_reach: float | None = None) -> EpsPolicy | None:
    """The policy behind an entry of :data:`EPS_SOURCES` (None for ``"manual"``).

    Args:
        name: The entry.
        home_reach: The robot's tool distance from its base at home [m]: the reach
            policy's radii (:meth:`ReachParams.around`); None: the defaults.

    Raises:
        ValueError: ``name`` is not one of :data:`EPS_SOURCES`.
    """
    if name == "manual":
        return None
    if name == "reach":
        return ReachEps(params=None if home_reach is None else ReachParams.around(home_reach))
    if name == "manipulability":
        return ManipulabilityEps()
    raise ValueError(f"unknown eps source {name!r}; choose one of {', '.join(EPS_SOURCES)}")
