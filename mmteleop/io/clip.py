"""A clip of a recording to show as frames: what the HTML and the video exports share.

A :class:`Clip` is the recording seen at a frame rate: the session time of each frame,
relative to the first recorded state (so it does not matter whether a recording starts
at ``t = 0``), and the state each frame shows. :func:`frame_camera` frames the robot and
the target; :func:`hud_text` is the line both exports print over the scene; and
:func:`mmteleop.io.atomic.atomic_output` writes the output files (an error leaves nothing).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mmteleop.exceptions import UsageError
from mmteleop.state import StepState
from mmteleop.weighting import WeightParams, section_activation, shares_percent

__all__ = [
    "CameraView",
    "Clip",
    "frame_camera",
    "hud_text",
    "session_time",
]


def session_time(t: np.ndarray, dt: float | None = None) -> np.ndarray:
    """Monotonic session time [s] from recorded simulated times, 0 at the first state.

    A reset of the robot restarts simulated time at 0; a pause leaves no gap. Each
    backwards jump (or a gap longer than a second) counts as one nominal step ``dt``
    (default: the median positive step).

    Args:
        t: Recorded times [s], shape (n,).
        dt: Nominal control period [s]; None: the median positive step.

    Returns:
        Session times [s], shape (n,), starting at 0.
    """
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return t.copy()
    d = np.diff(t)
    positive = d[d > 0]
    if dt is None:
        dt = float(np.median(positive)) if positive.size else 0.005
    d = np.where((d <= 0.0) | (d > 1.0), dt, d)
    return np.concatenate([[0.0], np.cumsum(d)])


@dataclass(frozen=True)
class Clip:
    """Frames of a recording between ``start`` and ``end`` of session time.

    Attributes:
        start: Session time of the first frame [s].
        end: Session time the clip ends at [s].
        fps: Frame rate of the clip [1/s] (at most the requested one, see ``max_frames``).
        frame_times: Session time of each frame [s], shape (n_frames,): ``start + k / fps``.
        indices: Index of the state each frame shows (the last one recorded at or before
            the frame's time), shape (n_frames,).
    """

    start: float
    end: float
    fps: float
    frame_times: np.ndarray
    indices: np.ndarray

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return len(self.frame_times)

    @property
    def duration(self) -> float:
        """Length of the clip [s]."""
        return self.end - self.start

    @classmethod
    def of(
        cls,
        states: Sequence[StepState],
        fps: float = 30.0,
        start: float | None = None,
        end: float | None = None,
        *,
        max_frames: int | None = None,
        dt: float | None = None,
    ) -> Clip:
        """The clip of ``states`` from ``start`` to ``end`` [s of session time].

        Args:
            states: The recorded states, in order.
            fps: Requested frame rate [1/s].
            start: First session time [s]; None: 0.
            end: Last session time [s]; None: the recording's end.
            max_frames: Cap on the number of frames: a longer clip gets a lower frame
                rate, ``max_frames / duration`` (the recording is decimated, never cut).
            dt: Nominal control period, for :func:`session_time`.

        Raises:
            UsageError: no states, a non-positive ``fps``, ``start`` not before ``end``,
                or ``start`` past the recording's end.
        """
        if not states:
            raise UsageError("the recording holds no states: nothing to export")
        if not (math.isfinite(fps) and fps > 0.0):
            raise UsageError(f"--fps must be a positive number, got {fps:g}")
        t = session_time(np.array([s.t for s in states]), dt)
        total = float(t[-1])
        lo = 0.0 if start is None else float(start)
        hi = total if end is None else min(float(end), total)
        if lo < 0.0 or not math.isfinite(lo):
            raise UsageError(f"--start must be >= 0 s, got {lo:g}")
        if end is not None and start is not None and float(end) <= lo:
            raise UsageError(f"--start {lo:g} s is not before --end {float(end):g} s")
        if lo > total or (lo == total and total > 0.0):
            raise UsageError(f"--start {lo:g} s is past the recording's end ({total:.3f} s)")
        rate = float(fps)
        if max_frames is not None and (hi - lo) * rate + 1 > max_frames:
            rate = (max_frames - 1) / (hi - lo)
        n = int(math.floor((hi - lo) * rate + 1e-9)) + 1
        frame_times = lo + np.arange(n) / rate
        idx = np.searchsorted(t, frame_times + 1e-9, side="right") - 1
        return cls(start=lo, end=hi, fps=rate, frame_times=frame_times,
                   indices=np.clip(idx, 0, len(states) - 1))


@dataclass(frozen=True)
class CameraView:
    """A perspective camera looking at the scene, z up.

    Attributes:
        position: Camera centre in the world frame [m], (3,).
        look_at: Point looked at, world frame [m], (3,).
        fov: Vertical field of view [rad].
    """

    position: np.ndarray
    look_at: np.ndarray
    fov: float


def frame_camera(states: Sequence[StepState], aspect: float = 16 / 9,
                 fov: float = math.radians(50.0), top: float = 1.2) -> CameraView:
    """A camera that sees the robot and the target throughout ``states``.

    The bounding box of the platform (with the robot's height), the end-effector and
    the target positions, padded by 0.25 m sideways, is viewed from the front left and
    above (azimuth -60°, elevation 25° around the box's centre), from the nearest
    distance at which all its corners are in view.

    Args:
        states: The states shown.
        aspect: Width / height of the view.
        fov: Vertical field of view [rad].
        top: Height above the platform kept in view [m] (the robot's; higher to keep
            a label over it in view too).
    """
    base = np.array([[s.base[0], s.base[1], 0.0] for s in states])
    pts = np.concatenate([
        base, base + [0.0, 0.0, float(top)],
        np.array([s.p_world_ee for s in states]),
        np.array([s.p_world_target for s in states]),
    ])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = max(0.6, 0.5 * float(np.linalg.norm(hi - lo)) + 0.25)
    half_v = fov / 2.0
    half_h = math.atan(math.tan(half_v) * aspect)
    az, el = math.radians(-60.0), math.radians(25.0)
    direction = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                          math.sin(el)])
    pad = np.array([0.25, 0.25, 0.1])
    corners = np.array([[x, y, z] for x in (lo[0] - pad[0], hi[0] + pad[0])
                        for y in (lo[1] - pad[1], hi[1] + pad[1])
                        for z in (max(0.0, lo[2] - pad[2]), hi[2] + pad[2])])
    # The nearest distance at which every corner of the (padded) box is in view,
    # within 92 % of each half-angle; the enclosing sphere's fit is the farthest.
    far = radius / math.sin(min(half_v, half_h))
    distance = far
    for scale in np.linspace(0.3, 1.0, 36):
        if _in_view(corners, centre, centre + scale * far * direction, 0.92 * half_v,
                    0.92 * half_h):
            distance = float(scale * far)
            break
    return CameraView(position=centre + distance * direction, look_at=centre, fov=fov)


def _in_view(points: np.ndarray, look_at: np.ndarray, position: np.ndarray, half_v: float,
             half_h: float) -> bool:
    """True if every point is inside the camera's view (half-angles [rad])."""
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = points - position
    z = d @ forward
    if np.any(z <= 0.1):
        return False
    return bool(np.all(np.abs(d @ right) / z <= math.tan(half_h))
                and np.all(np.abs(d @ up) / z <= math.tan(half_v)))


def hud_text(t: float, state: StepState, weights: WeightParams | None = None,
             names: Sequence[str] = ("platform", "arm"),
             activations: Sequence[float] | None = None) -> str:
    """The line shown over the scene, in the page's words (issue 25: one vocabulary):
    the recording's time ``t`` [s], ε, each section's **share** of the motion in percent
    (summing to 100, as the page's *Work split*) and, after them, the **activations**
    (1 free, 0 frozen; no percent sign): ``"t =  12.3 s   ε = 0.40   platform  64 %
    arm  36 %   (activations 0.72 / 0.40)"``.

    Args:
        t: Recording (session) time [s].
        state: The state shown (its ``eps``).
        weights: The embedded robot's weight parameters (eqs. 9-11).
        names: The sections' names, base to tip.
        activations: Their activations (default: the embedded robot's at ``state.eps``).
    """
    a = (section_activation(state.eps, weights) if activations is None
         else tuple(float(x) for x in activations))
    shares = "   ".join(f"{n} {p:3d} %" for n, p in zip(names, shares_percent(a), strict=True))
    return (f"t = {t:5.1f} s   ε = {state.eps:.2f}   {shares}   (activations "
            + " / ".join(f"{x:.2f}" for x in a) + ")")


