"""Safety mechanisms beyond the paper: joint position limits, input velocity limits and
the manipulability measure used near singularities.

* **Joint position limits** (in the spirit of the paper's ref. [5], Huang et al.): an
  arm joint that moves towards one of its limits and is within ``margin`` of it has
  its activation (its entry of ``W^{-1}``, eqs. 15-16) multiplied by

  ``g_i = smoothstep(d_i / margin)``,  ``smoothstep(x) = 3 x^2 - 2 x^3`` on [0, 1],

  where ``d_i`` is its distance to the limit it is heading for. ``g_i`` falls
  continuously (C^1) from 1 at the edge of the margin to 0 at the limit, where the
  joint is frozen exactly (an infinite weight). Moving away from a limit is never
  slowed. As a last resort :meth:`JointLimits.clip_velocity` clips a step so that no
  joint ends it beyond a limit.
* **Velocity limits**: :class:`VelocityLimits` holds them; the controller meets them by
  saturation in the null space (:mod:`mmteleop.control.saturation`). The uniform scale
  :func:`velocity_scale` (every input slowed by one factor) is that solver's feasible
  start, and what the pink comparison controller applies.
* **Manipulability** (Yoshikawa): ``w = sqrt(det(J_a J_a^T))`` of the arm's position
  Jacobian ``J_a = J_p[:, 2:]``, shape (3, 8) [m^3 per rad^3]; 0 at a singularity.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from mmteleop.robot.joints import N_ARM, N_INPUTS
from mmteleop.robot.urdf import ARM_POSITION_LIMITS, ARM_VELOCITY_LIMIT

if TYPE_CHECKING:
    from mmteleop.model import RobotModel

__all__ = [
    "DEFAULT_LIMIT_MARGIN",
    "N_ARM",
    "JointLimits",
    "VelocityLimits",
    "clip_joint_velocity",
    "joint_clearance",
    "joint_step_within",
    "manipulability",
    "manipulability_gradient",
    "smoothstep",
    "velocity_scale",
]

DEFAULT_LIMIT_MARGIN = 0.2
"""Width of the zone inside each joint limit where the joint is slowed down [rad]."""


def smoothstep(x: np.ndarray | float) -> np.ndarray:
    """``3 x^2 - 2 x^3`` with ``x`` clipped to [0, 1]: 0 -> 0, 1 -> 1, zero slope at both."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return np.asarray(x * x * (3.0 - 2.0 * x))


# ------------------------------------------- scalar helpers (the kernel compiles these)


def joint_clearance(q_i: float, dq_i: float, lower_i: float, upper_i: float) -> float:
    """Distance [rad] of joint ``i`` at ``q_i`` to the limit it heads for with ``dq_i``.

    ``upper_i - q_i`` if ``dq_i > 0``, else ``q_i - lower_i`` (a NaN stays NaN).
    """
    return upper_i - q_i if dq_i > 0.0 else q_i - lower_i


def joint_step_within(q_i: float, dq_i: float, dt: float, lower_i: float, upper_i: float) -> bool:
    """Whether ``q_i + dq_i dt`` ends within ``[lower_i, upper_i]`` (a NaN counts as within)."""
    q_next = q_i + dq_i * dt
    return not (q_next > upper_i or q_next < lower_i)


def clip_joint_velocity(
    q_i: float, dq_i: float, dt: float, lower_i: float, upper_i: float
) -> float:
    """``dq_i`` clipped to ``[min(0, (lower_i - q_i) / dt), max(0, (upper_i - q_i) / dt)]``.

    Bit for bit ``np.clip(dq, np.minimum(0, lo), np.maximum(0, hi))``: NaN propagates
    through the bounds as in numpy, a tie keeps ``0.0`` in the bounds and the bound
    in the clip.
    """
    hi = (upper_i - q_i) / dt
    hi = 0.0 if 0.0 >= hi else hi  # np.maximum(0.0, hi), NaN kept
    lo = (lower_i - q_i) / dt
    lo = 0.0 if 0.0 <= lo else lo  # np.minimum(0.0, lo), NaN kept
    v = dq_i
    if not math.isnan(v):
        v = v if v > lo else lo
    if not math.isnan(v):
        v = v if v < hi else hi
    return v


def velocity_scale(eta: Sequence[float], limits: Sequence[float]) -> float:
    """Largest ``c`` in (0, 1] with ``|c eta_k| <= limits_k`` for every input ``k``.

    ``c = min(1, min_k limits_k / |eta_k|)``; 0 if some ``eta_k`` is not finite (stop
    rather than send garbage). Works on lists (the numpy side) and float64 arrays (the
    kernel) alike.

    Args:
        eta: The inputs, 10 values.
        limits: Their velocity limits, 10 values > 0.
    """
    worst = 0.0
    for k in range(len(eta)):
        if not math.isfinite(eta[k]):
            return 0.0
        worst = max(worst, abs(eta[k]) / limits[k])
    return 1.0 if worst <= 1.0 else 1.0 / worst


# ------------------------------------------------------------------------- values


def _check_tuple(name: str, values: tuple[float, ...], n: int) -> None:
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be {n} finite numbers, got {values!r}")


def _check_limits(lower: tuple[float, ...], upper: tuple[float, ...]) -> None:
    if len(lower) != len(upper) or any(math.isnan(v) for v in (*lower, *upper)):
        raise ValueError(f"lower and upper must be as many numbers (no NaN), got {lower!r}, "
                         f"{upper!r}")


@dataclass(frozen=True)
class JointLimits:
    """Position limits of a robot's section joints and the width of the slow-down zone.

    The defaults are the embedded robot's 8 arm joints; :meth:`from_model` gives any
    robot's (a continuous joint has infinite limits: it is never slowed).

    Attributes:
        lower: Lower limits of the section joints in input order [rad or m].
        upper: Upper limits, as many, each > its lower one (``inf`` for none).
        margin: Width of the zone inside each limit where a joint heading for the
            limit has its activation ramped down to 0 [rad], > 0; a joint whose range
            is shorter than 4 margins gets a quarter of its range (:attr:`margins`:
            TIAGo's 0.35-m torso lift 0.0875 m), so that its home is not inside it.
    """

    lower: tuple[float, ...] = tuple(lo for lo, _ in ARM_POSITION_LIMITS)
    upper: tuple[float, ...] = tuple(hi for _, hi in ARM_POSITION_LIMITS)
    margin: float = DEFAULT_LIMIT_MARGIN

    def __post_init__(self) -> None:
        _check_limits(self.lower, self.upper)
        if any(hi <= lo for lo, hi in zip(self.lower, self.upper)):
            raise ValueError("every upper limit must exceed its lower limit")
        if not (math.isfinite(self.margin) and self.margin > 0.0):
            raise ValueError(f"margin must be finite and > 0, got {self.margin!r}")

    @classmethod
    def from_model(cls, model: RobotModel, margin: float = DEFAULT_LIMIT_MARGIN) -> JointLimits:
        """The limits written in the model's URDF (``model.joint_lower``/``joint_upper``)."""
        return cls(
            lower=tuple(float(v) for v in model.joint_lower),
            upper=tuple(float(v) for v in model.joint_upper),
            margin=margin,
        )

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.lower)

    @cached_property
    def bounded(self) -> np.ndarray:
        """Which joints have finite limits (the others are continuous), shape (n,) bool."""
        out = np.isfinite(self.lower_array) & np.isfinite(self.upper_array)
        out.flags.writeable = False
        return out

    @cached_property
    def lower_array(self) -> np.ndarray:
        """Lower limits [rad], shape (n,) (read-only)."""
        out = np.array(self.lower)
        out.flags.writeable = False
        return out

    @cached_property
    def upper_array(self) -> np.ndarray:
        """Upper limits [rad], shape (n,) (read-only)."""
        out = np.array(self.upper)
        out.flags.writeable = False
        return out

    @property
    def middle(self) -> np.ndarray:
        """Middle of each joint's range [rad], shape (n,) (NaN for a continuous joint)."""
        with np.errstate(invalid="ignore"):  # -inf + inf: the documented NaN
            return 0.5 * (self.lower_array + self.upper_array)

    @property
    def half_range(self) -> np.ndarray:
        """Half of each joint's range [rad], shape (n,) (inf for a continuous joint)."""
        return 0.5 * (self.upper_array - self.lower_array)

    @cached_property
    def margins(self) -> np.ndarray:
        """Each joint's margin: ``min(margin, range / 4)`` [rad or m], shape (n,) (read-only)."""
        out = np.minimum(self.margin, 0.25 * (self.upper_array - self.lower_array))
        out.flags.writeable = False
        return out

    @cached_property
    def _margin_list(self) -> tuple[float, ...]:
        return tuple(float(m) for m in self.margins)

    def factors(self, q_arm: np.ndarray, dq_arm: np.ndarray) -> np.ndarray:
        """Activation factors ``g_i`` in [0, 1] for joints moving with ``dq_arm``.

        ``g_i = smoothstep(d_i / margin_i)`` (:attr:`margins`) with ``d_i = upper_i - q_i`` if
        ``dq_i > 0``, ``q_i - lower_i`` if ``dq_i < 0``; ``g_i = 1`` if ``dq_i = 0``.

        Args:
            q_arm: Arm joint positions [rad], shape (8,).
            dq_arm: Arm joint velocities the controller would command [rad/s], shape (8,).

        Returns:
            The factors, shape (8,); exactly 1 for every joint outside its margin.
        """
        q_arm = np.asarray(q_arm, dtype=float)
        dq_arm = np.asarray(dq_arm, dtype=float)
        d = np.where(dq_arm > 0.0, self.upper_array - q_arm, q_arm - self.lower_array)
        margins = self.margins
        if bool(np.all(d >= margins)):  # the usual case: nothing near a limit
            return np.ones_like(d)
        g = smoothstep(d / margins)
        return np.where(dq_arm == 0.0, 1.0, g)

    def clear_of_margins(self, q_arm: np.ndarray, dq_arm: np.ndarray) -> bool:
        """Whether :meth:`factors` would be all 1: no joint within its margin of the limit
        it is heading for (``d_i >= margin_i``, the same ``d_i``).

        The controller's fast path (plain floats, no numpy calls): joint-limit fading
        needs a second pass only when this is False.
        """
        for qi, dqi, lo, hi, margin in zip(q_arm.tolist(), dq_arm.tolist(), self.lower,
                                           self.upper, self._margin_list):
            if not joint_clearance(qi, dqi, lo, hi) >= margin:  # also False for NaN
                return False
        return True

    def step_within(self, q_arm: np.ndarray, dq_arm: np.ndarray, dt: float) -> bool:
        """Whether ``q_arm + dq_arm dt`` ends within every limit (no clip needed).

        ``not (any(q_next > upper) or any(q_next < lower))`` in plain floats, with
        ``q_next`` rounded as numpy rounds it (a NaN counts as within, as there).
        """
        return all(
            joint_step_within(qi, dqi, dt, lo, hi)
            for qi, dqi, lo, hi in zip(q_arm.tolist(), dq_arm.tolist(), self.lower, self.upper)
        )

    def clip_velocity(self, q_arm: np.ndarray, dq_arm: np.ndarray, dt: float) -> np.ndarray:
        """``dq_arm`` clipped so that ``q_arm + dq_arm dt`` stays within the limits.

        A joint already beyond a limit may stay there or move back but never further
        out; the clip never pushes a joint.

        Args:
            q_arm: Arm joint positions [rad], shape (8,).
            dq_arm: Arm joint velocities [rad/s], shape (8,).
            dt: Step length [s], > 0.

        Returns:
            The clipped velocities, shape (8,), fresh (:func:`clip_joint_velocity`).
        """
        q_list = np.asarray(q_arm, dtype=float).tolist()
        dq_list = np.asarray(dq_arm, dtype=float).tolist()
        return np.array([
            clip_joint_velocity(qi, dqi, dt, lo, hi)
            for qi, dqi, lo, hi in zip(q_list, dq_list, self.lower, self.upper)
        ])

    def violation(self, q_arm: np.ndarray) -> float:
        """How far the worst joint is beyond its limit [rad]; <= 0 when all are inside."""
        q_arm = np.asarray(q_arm, dtype=float)
        return float(np.max(np.maximum(q_arm - self.upper_array, self.lower_array - q_arm)))


@dataclass(frozen=True)
class VelocityLimits:
    """Largest magnitude of each input of ``eta``.

    The embedded robot's by name (``eta = [v_x, omega, qdot_1 .. qdot_8]``), any
    robot's as ``values`` (:meth:`of`; :meth:`from_model` reads a description's).

    Attributes:
        v_x: Forward velocity of the platform [m/s], > 0.
        omega: Yaw rate of the platform [rad/s], > 0.
        arm: Arm joint velocities ``qdot_1 .. qdot_8`` [rad/s], 8 values > 0
            (default: the URDF's ``ARM_VELOCITY_LIMIT``).
        values: Every input's limit in input order, > 0; if given, it replaces the
            three fields above (any number of inputs).
    """

    v_x: float = 1.0
    omega: float = 1.5
    arm: tuple[float, ...] = (ARM_VELOCITY_LIMIT,) * N_ARM
    values: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.values is None:
            _check_tuple("arm", self.arm, N_ARM)
        values = self._values
        if not values or not all(math.isfinite(v) and v > 0.0 for v in values):
            raise ValueError(f"velocity limits must be finite and > 0, got {values!r}")

    @classmethod
    def of(cls, values: Sequence[float]) -> VelocityLimits:
        """Limits of any robot, one per input in input order."""
        return cls(values=tuple(float(v) for v in values))

    @classmethod
    def from_model(cls, model: RobotModel) -> VelocityLimits:
        """The limits of the model's description (its URDF's or its own, docs/robots.md)."""
        return cls.of(model.velocity_limits.tolist())

    def as_array(self) -> np.ndarray:
        """The limits in input order, shape (n_inputs,)."""
        return np.array(self._values)

    @cached_property
    def _values(self) -> tuple[float, ...]:
        """The limits in input order, as floats (built once)."""
        if self.values is not None:
            return self.values
        return (self.v_x, self.omega, *self.arm)

    def scale(self, eta: np.ndarray) -> float:
        """Largest ``c`` in (0, 1] with ``|c eta_i| <= limit_i`` for every input.

        :func:`velocity_scale`: ``c = min(1, min_i limit_i / |eta_i|)``; 1 if ``eta``
        is within the limits. A non-finite ``eta`` gives 0 (stop rather than send
        garbage).
        """
        return velocity_scale(np.asarray(eta, dtype=float).tolist(), self._values)


def manipulability(J_p: np.ndarray, n_base: int | None = None) -> float:
    """Yoshikawa's measure ``sqrt(det(J_a J_a^T))`` of the joints' position Jacobian.

    Args:
        J_p: Position Jacobian in input space, shape (3, n); its joint columns
            ``J_a = J_p[:, n_base:]`` are used.
        n_base: Number of base inputs before the joints; None: 2 if ``J_p`` has the
            embedded robot's 10 columns, else ``J_p`` is taken as ``J_a``.

    Returns:
        ``w >= 0`` [m^3 per rad^3]; 0 at a singular configuration of the joints.
    """
    if n_base is None:
        n_base = 2 if J_p.shape[1] == N_INPUTS else 0
    J_a = J_p[:, n_base:]
    return math.sqrt(max(0.0, float(np.linalg.det(J_a @ J_a.T))))


def manipulability_gradient(
    model: RobotModel, q: np.ndarray, step: float = 1e-6
) -> np.ndarray:
    """Gradient of Yoshikawa's ``w = sqrt(det(J_a J_a^T))`` w.r.t. the section joints.

    Central differences of :func:`manipulability` (two evaluations of the Jacobian per
    joint, :meth:`RobotModel.displaced`). ``w`` does not depend on the base's pose.

    Args:
        model: The robot model.
        q: Configuration, shape (nq,).
        step: Difference step [rad or m].

    Returns:
        ``dw/dq_joints`` in input order, shape (n_joints,).
    """
    grad = np.empty(model.n_joints)
    nb = model.n_base
    for i in range(model.n_joints):
        w_plus = manipulability(model.kinematics(model.displaced(q, i, step)).J_p, nb)
        w_minus = manipulability(model.kinematics(model.displaced(q, i, -step)).J_p, nb)
        grad[i] = (w_plus - w_minus) / (2.0 * step)
    return grad
