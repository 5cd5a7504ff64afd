"""Velocity-mode teleoperation: a master device's velocities integrated into the target.

A master device (a gamepad, a SpaceMouse, the keyboard, a script) gives *velocities*,
not poses: the operator pushes a stick and the target moves while it is pushed. This
module is the device-independent part, pure and without threads:

* :class:`MasterSample` — what a device says at one instant (the protocol's value);
* :class:`MasterInput` — the protocol a device implements for ``serve --master``;
* :class:`MasterSettings` — speeds, dead zone, rate cap;
* :class:`MasterIntegrator` — integrates samples into a target pose and ε at the
  device's own rate (capped), in the camera's frame, kept on the target's leash
  (:class:`~mmteleop.runtime.leash.TargetLeash`: the same one as for typed targets).

Frames. A sample's ``linear`` and ``angular`` parts are given in ``frame``:

* ``"view"`` (the default): x is the camera's *right*, y its *view direction*, both
  projected onto the horizontal plane, z the world's *up*. Pushing a stick forward
  moves the target away from the viewer, whichever way the camera looks. Angular
  components are about these axes: x pitch, y roll, z yaw.
* ``"world"``: the world's x, y, z.

Dead-man. While ``deadman`` is False nothing moves: the target holds where it is
(the robot still converges to it). Each press starts from the loop's current target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mmteleop.exceptions import InputError
from mmteleop.quaternion import quat_multiply
from mmteleop.runtime.attitude import AttitudeAnchor
from mmteleop.runtime.leash import TargetLeash

FRAMES = ("view", "world")
"""The frames a :class:`MasterSample` may be given in (see the module docstring)."""
MAX_DEVICE_RATE = 250.0
"""Highest integration rate any device may ask for [Hz]."""


@dataclass(frozen=True)
class MasterSample:
    """What a master device says at one instant (dimensionless: fractions of the
    :class:`MasterSettings`' maxima, so a device needs to know no units).

    Attributes:
        linear: Target velocity (3,), each in [-1, 1] (clipped), as a fraction of
            ``MasterSettings.speed``, in ``frame``.
        angular: Target angular velocity (3,), each in [-1, 1], as a fraction of
            ``MasterSettings.rotation_rate``, about ``frame``'s axes.
        eps: Absolute ε in [0, 1], or None (then ``eps_rate`` applies).
        eps_rate: Rate of ε (in [-1, 1], a fraction of ``MasterSettings.eps_rate``).
        deadman: True while the operator holds the dead-man: False, the target holds.
        frame: ``"view"`` or ``"world"`` (:data:`FRAMES`).
        axes: The device's raw values, for the record (any length, not interpreted).
        attitude: The device's absolute attitude (4,) wxyz in a fixed frame of its own
            whose z is up (a phone), or None. While given, it sets the target's
            orientation (absolute-relative to the press of the dead-man:
            :class:`~mmteleop.runtime.attitude.AttitudeAnchor`) and ``angular`` is
            ignored.
    """

    linear: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular: tuple[float, float, float] = (0.0, 0.0, 0.0)
    eps: float | None = None
    eps_rate: float = 0.0
    deadman: bool = False
    frame: str = "view"
    axes: tuple[float, ...] = field(default=(), compare=False)
    attitude: tuple[float, float, float, float] | None = None


@runtime_checkable
class MasterInput(Protocol):
    """A master device driven from Python (``mmteleop serve --master SCRIPT.py``).

    The server calls :meth:`read` at :attr:`rate` (capped at
    :data:`MAX_DEVICE_RATE`) on a thread of its own and integrates what it returns
    (:class:`MasterIntegrator`); a ``read`` that raises counts as the dead-man released.
    An optional ``close()`` is called when the server stops.

    Attributes:
        name: Shown on the page and in the recording's metadata.
        rate: How often to read the device [Hz].
    """

    name: str
    rate: float

    def read(self) -> MasterSample:
        """The device's state now (never blocks for long: it runs at :attr:`rate`)."""
        ...


def _positive(value: Any, name: str, hi: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(x) and 0.0 < x <= hi):
        raise InputError(f"{name} must be in (0, {hi:g}], got {value!r}")
    return x


@dataclass(frozen=True)
class MasterSettings:
    """How fast a full deflection moves the target.

    Attributes:
        speed: Target speed at full deflection [m/s].
        rotation_rate: Target rotation rate at full deflection [rad/s].
        eps_rate: ε's rate at full deflection [1/s].
        dead_zone: Deflections below this (per axis, in [0, 0.9]) count as zero; the
            rest is rescaled so that the output still starts at 0 and ends at 1.
        max_rate: Highest integration rate [Hz]: samples closer together only update
            the velocity, the next integration covers the whole time.
        max_dt: Longest time one sample integrates [s] (a stalled device, or a network
            hiccup, never jumps the target).
    """

    speed: float = 0.25
    rotation_rate: float = 0.8
    eps_rate: float = 0.5
    dead_zone: float = 0.1
    max_rate: float = 60.0
    max_dt: float = 0.1

    def __post_init__(self) -> None:
        _positive(self.speed, "speed", 2.0)
        _positive(self.rotation_rate, "rotation_rate", 6.0)
        _positive(self.eps_rate, "eps_rate", 10.0)
        _positive(self.max_rate, "max_rate", MAX_DEVICE_RATE)
        _positive(self.max_dt, "max_dt", 1.0)
        dz = self.dead_zone
        if not (isinstance(dz, (int, float)) and math.isfinite(dz) and 0.0 <= dz <= 0.9):
            raise InputError(f"dead_zone must be in [0, 0.9], got {dz!r}")


def dead_zoned(x: Any, dead_zone: float) -> np.ndarray:
    """``x`` (any shape) clipped to [-1, 1], zero inside ``dead_zone`` and rescaled
    beyond it: ``sign(x) max(0, |x| - dz) / (1 - dz)``. Non-finite values count as 0."""
    a = np.nan_to_num(np.asarray(x, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    a = np.clip(a, -1.0, 1.0)
    return np.sign(a) * np.maximum(0.0, np.abs(a) - dead_zone) / (1.0 - dead_zone)


def view_axes(forward: Any = None, screen_up: Any = None) -> np.ndarray:
    """The ``"view"`` frame's axes as the columns of a (3, 3) rotation: right, the view
    direction projected on the horizontal plane, and the world's up (z).

    Args:
        forward: The camera's view direction (3,), world frame (any length); None: +y.
        screen_up: The camera's up on screen (3,), used when it looks (almost) straight
            down or up (then the screen's up is "forward"); None: +y.
    """
    for v in (forward, screen_up, (0.0, 1.0, 0.0)):
        if v is None:
            continue
        h = np.array(v, dtype=float).reshape(3)
        h[2] = 0.0
        n = float(np.linalg.norm(h))
        if math.isfinite(n) and n > 1e-3:
            fwd = h / n
            break
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(fwd, up)
    return np.column_stack([right, fwd, up])


def rotation_quat(omega: np.ndarray) -> np.ndarray:
    """The unit quaternion (4,) wxyz of the rotation vector ``omega`` (3,) [rad]."""
    angle = float(np.linalg.norm(omega))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), *(s * omega)])


def unit_attitude(attitude: Any) -> np.ndarray | None:
    """``attitude`` (4,) wxyz normalised, or None if it is none, not finite or far from
    unit length (a device's junk never turns the target)."""
    if attitude is None:
        return None
    try:
        a = np.asarray(attitude, dtype=float).reshape(4)
    except (TypeError, ValueError):
        return None
    n = float(np.linalg.norm(a))
    return a / n if math.isfinite(n) and 0.5 < n < 2.0 else None


@dataclass(frozen=True)
class MasterStep:
    """What one integration gives (a value).

    Attributes:
        p: Target position (3,), world [m], on the leash.
        q: Target orientation (4,), wxyz.
        eps: The new ε, or None if ε is unchanged.
        moved: True if the pose changed (then send it).
        leashed: True if the leash (or the box) held the position back.
    """

    p: np.ndarray
    q: np.ndarray
    eps: float | None
    moved: bool
    leashed: bool


class MasterIntegrator:
    """Integrates :class:`MasterSample` s into a target pose and ε (pure: no threads,
    no clock; the caller passes the time).

    Args:
        settings: Speeds, dead zone, rate cap.
        leash: The target's leash around the end effector (the loop's,
            ``loop.status().limits.leash``: one definition for typed and driven targets).
        box: ``(lower, upper)`` corners (3,) of the target box [m], or None.
    """

    def __init__(self, settings: MasterSettings | None = None,
                 leash: TargetLeash | None = None,
                 box: tuple[Any, Any] | None = None) -> None:
        self.settings = settings or MasterSettings()
        self.leash = leash or TargetLeash()
        self.box = None if box is None else (np.asarray(box[0], float), np.asarray(box[1], float))
        self.engaged = False
        """True while the dead-man is held (and the integrator was seeded)."""
        self._p = np.zeros(3)
        self._q = np.array([1.0, 0.0, 0.0, 0.0])
        self._eps = 0.0
        self._t = 0.0
        self._anchor: AttitudeAnchor | None = None
        self._attitude: np.ndarray | None = None

    @property
    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The integrated target ``(p (3,), q (4,))`` (copies)."""
        return self._p.copy(), self._q.copy()

    def resync(self, p: Any, q: Any | None = None, eps: float | None = None) -> None:
        """Carry on from ``p`` (3,) [m], ``q`` (4,) and ``eps`` (what the loop applied,
        when it differs: clamped, or set by another control). A new ``q`` re-anchors an
        attitude device's mapping there (at the attitude last seen)."""
        self._p = np.array(p, dtype=float).reshape(3)
        if q is not None:
            self._q = np.array(q, dtype=float).reshape(4)
            if self._anchor is not None and self._attitude is not None:
                self._anchor = self._anchor.rebase(self._attitude, self._q)
        if eps is not None:
            self._eps = float(eps)

    def release(self) -> None:
        """The dead-man is released (or the device is gone): the target holds."""
        self.engaged = False
        self._anchor = None

    def step(self, sample: MasterSample, t: float, *, target: tuple[Any, Any],
             ee_position: Any, eps_now: float, forward: Any = None,
             screen_up: Any = None) -> MasterStep | None:
        """Integrate ``sample``, received at time ``t`` [s] (any monotonic clock).

        Args:
            sample: The device's state.
            t: When it was taken [s].
            target: The loop's current target ``(p (3,), q (4,))``: where a new press
                of the dead-man starts from.
            ee_position: The end effector's position (3,) [m]: the leash's centre.
            eps_now: The loop's current ε (where a new press starts from).
            forward: The camera's view direction (3,) for the ``"view"`` frame.
            screen_up: The camera's up on screen (3,) (see :func:`view_axes`).

        Returns:
            The new target, or None when nothing is to be sent (dead-man released, the
            press that seeds, or a sample within ``1 / max_rate`` of the last one).
        """
        s = self.settings
        if not sample.deadman:
            self.release()
            return None
        axes = np.eye(3) if sample.frame == "world" else view_axes(forward, screen_up)
        if not self.engaged:  # a new press: start from where the loop is
            self.engaged = True
            self._anchor = None
            self.resync(target[0], target[1], eps_now)
            self._t = t
            self._anchor_at(sample, axes)
            return self._absolute_eps_only(sample)
        elapsed = t - self._t
        if elapsed < 1.0 / s.max_rate:
            return None
        self._t = t
        dt = min(elapsed, s.max_dt)
        lin = dead_zoned(sample.linear, s.dead_zone).reshape(-1)[:3]
        ang = dead_zoned(sample.angular, s.dead_zone).reshape(-1)[:3]
        p0, q0 = self._p, self._q
        p = p0 + axes @ (lin * (s.speed * dt))
        free = p.copy()
        if self.box is not None:
            p = np.clip(p, self.box[0], self.box[1])
        p = self.leash.apply(p, ee_position) if np.any(p != p0) else p
        q = q0
        if sample.attitude is not None:
            att = unit_attitude(sample.attitude)
            if self._anchor is None:  # the attitude came after the press
                self._anchor_at(sample, axes)
            elif att is not None:
                self._attitude = att
                q = self._anchor.target_for(att)
        elif np.any(ang != 0.0):
            q = quat_multiply(rotation_quat(axes @ (ang * (s.rotation_rate * dt))), q0)
            q = q / float(np.linalg.norm(q))
        self._p, self._q = p, q
        eps = self._eps_after(sample, dt)
        moved = bool(np.any(p != p0) or np.any(q != q0))
        return MasterStep(p.copy(), q.copy(), eps, moved, bool(np.any(free != p)))

    def _anchor_at(self, sample: MasterSample, axes: np.ndarray) -> None:
        """Anchor an attitude device's mapping at the current target (if it has one)."""
        att = unit_attitude(sample.attitude)
        if att is None:
            return
        self._attitude = att
        self._anchor = AttitudeAnchor.press(self._attitude, self._q, axes[:, 1])

    def _absolute_eps_only(self, sample: MasterSample) -> MasterStep | None:
        eps = self._eps_after(sample, 0.0)
        if eps is None:
            return None
        return MasterStep(self._p.copy(), self._q.copy(), eps, False, False)

    def _eps_after(self, sample: MasterSample, dt: float) -> float | None:
        """ε after ``dt`` [s]: the absolute value, or the rate integrated; None if
        unchanged."""
        if sample.eps is not None:
            e = float(sample.eps)
            value = min(1.0, max(0.0, e)) if math.isfinite(e) else self._eps
        else:
            rate = float(dead_zoned(sample.eps_rate, self.settings.dead_zone))
            value = min(1.0, max(0.0, self._eps + rate * self.settings.eps_rate * dt))
        if value == self._eps:
            return None
        self._eps = value
        return value
