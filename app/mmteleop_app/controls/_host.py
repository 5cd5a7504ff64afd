"""What the controls of one browser need of it and of the app, and the state they share.

Every callback acts only if the event comes from the operator
(:meth:`Host.is_operator`); a watcher's input is pushed back to what the loop runs.
Values go through the loop's validating setters (which clamp, or raise ValueError to
keep the previous value) as requests that are never waited for (``Host.requests``, a
:class:`~mmteleop.runtime.LatestOnly`: at most one waits per control, the newest); the
value applied is shown back, when its answer comes, where it differs from what was
typed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import viser

from mmteleop.runtime import (
    LatestOnly,
    LoopClient,
    LoopGone,
    LoopStats,
    LoopStatus,
    OperatorAccess,
    OperatorSeat,
    RateLimitedLog,
    ReachCheck,
    RecordingStatus,
)
from mmteleop.runtime.commands import ReleaseOperator
from mmteleop.runtime.demonstrations import DemoSession
from mmteleop.runtime.input_map import InputMap

from ..downloads import Downloads


class Page(Protocol):
    """The live app as its controls see it (:class:`mmteleop_app.teleop.TeleopApp`)."""

    loop: LoopClient
    seat: OperatorSeat
    access: OperatorAccess
    reach: ReachCheck | None
    recordings_dir: Path
    recordings_dir_explicit: bool
    last_recording: Path | None
    last_identity: tuple[int, int] | None
    downloads: Downloads
    refusals: RateLimitedLog
    demos: DemoSession | None
    """The demonstrations being collected (``serve --collect``), else None."""
    input_map: InputMap
    """The devices' mapping (``serve --input-map``)."""

    def remember_recording(self, status: RecordingStatus) -> None:
        """The recording *Download last recording* sends from now on."""

    closed: bool
    """True once the app is closing (its loop stopping or stopped)."""

    def on_loop(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on viser's event loop (where the controls' handlers run)."""

    def refresh_roles(self) -> None:
        """Re-evaluate every client's enabled inputs."""

    def loop_stats(self) -> LoopStats:
        """The loop's statistics (cached)."""
        ...

    def viewer_count(self) -> int:
        """Browsers connected."""
        ...


def release_hold(app: Page) -> None:
    """Tell the loop that nobody operates (it holds the pose). Nothing to do, and nothing
    raised, once the loop has ended or while the app closes: a stop is a normal event
    (issue 25, item 9; issue 26, H7)."""
    if app.closed:
        return
    try:
        app.loop.submit(ReleaseOperator())  # never waited for; after what was sent
    except LoopGone:
        pass


class Shown:
    """What one browser's controls show of the loop's values (to push back a
    watcher's input, and to send only what changed).

    Args:
        loop: The loop whose current command and gains are shown first.
    """

    def __init__(self, loop: LoopClient) -> None:
        cmd = loop.status().command
        self.p = np.array(cmd.p_world_target, float)
        """Target position (3,) [m]."""
        self.q = np.array(cmd.q_world_target, float)
        """Target orientation (4,), wxyz."""
        self.eps = float(cmd.eps)
        self.v_y = float(cmd.v_y)
        """Slip [m/s]."""
        gains = loop.status().gains
        self.gains = (float(gains.kp), float(gains.ko))
        """``(K_p, K_o)`` [1/s]."""
        self.text: dict[str, str] = {}
        """Markdown shown, by key."""
        self.role: tuple[Any, ...] | None = None
        """What the enabled inputs were last computed from (None: recompute)."""
        self.dragging = False
        """True between a gizmo drag's start and end."""
        self.told_leash = False
        """True once this drag was told that the target was kept within its leash."""
        self.box_at = 0.0
        """When a drag's answer last wrote the target box (``time.monotonic()``)."""
        self.box_stale = False
        """True if the box does not show :attr:`p` yet (a drag's answer skipped it)."""
        self.gizmo_mode = "Move"
        """The gizmo's mode (``controls.target.GIZMO_MODES``)."""


@dataclass(frozen=True)
class Role:
    """What decides which of a browser's inputs are enabled.

    Attributes:
        operator: This browser operates.
        scenario: A scenario drives the robot.
        recording: A recording is in progress.
        paused: The loop is paused.
        eps_source: Where ε comes from.
    """

    operator: bool
    scenario: bool
    recording: bool
    paused: bool
    eps_source: str

    @property
    def drives(self) -> bool:
        """The operator's inputs of the robot's motion act: it operates, and no
        scenario drives."""
        return self.operator and not self.scenario


@dataclass(frozen=True)
class Bound:
    """A control that shows one value of the loop's status, and when it is enabled
    (:meth:`Host.bind`): the view pushes the loop's value into its widget whenever
    they differ (the loop or another browser changed it), but while a request of
    ``key`` is out (its own answer shows then).

    Attributes:
        key: The key of its requests (:class:`~mmteleop.runtime.LatestOnly`).
        handle: The widget.
        read: Its value in the loop's status (None: it shows none, it is only enabled
            or disabled).
        enabled: When the widget is enabled, for this browser's role.
    """

    key: str
    handle: Any
    read: Callable[[LoopStatus], Any] | None
    enabled: Callable[[Role], bool]


class Host(Protocol):
    """One browser's view as its controls see it (:class:`mmteleop_app.client_view.ClientView`)."""

    app: Page
    shown: Shown
    requests: LatestOnly
    gizmo: viser.TransformControlsHandle
    target: viser.GuiVector3Handle
    rpy: viser.GuiVector3Handle
    token_in: viser.GuiTextHandle
    file_name: viser.GuiTextHandle

    def is_operator(self, event: Any) -> bool:
        """True if ``event`` comes from this client while it operates; else notify."""
        ...

    def notify(self, title: str, body: str, color: Any = "red") -> None:
        """Pop a notification in this browser."""

    def rejected(self, what: str, exc: Exception) -> None:
        """Say that ``what`` was invalid and the previous value kept."""

    def refresh_role(self, status: LoopStatus | None = None) -> None:
        """Enable or disable inputs for the current role (``status``: the loop's, if
        just read)."""

    def force_gizmo_pose(self, p: np.ndarray, q: np.ndarray) -> None:
        """Put the gizmo at ``(p, q)`` (sent even if viser believes it is there)."""

    def show_target(self, p: np.ndarray, q: np.ndarray, *, force: bool = False) -> None:
        """Show the target pose in the box and the gizmo."""

    def bind(self, control: Bound) -> None:
        """Keep ``control``'s widget showing its value of the loop, and enable it by
        its rule (the controls' own, so that a new one is added in its module alone)."""


def vec3(p: Any) -> tuple[float, float, float]:
    """``p`` as three plain floats."""
    a = np.asarray(p, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def same_vector(applied: np.ndarray, sent: Any) -> bool:
    """True if ``sent`` (anything a browser sent) equals ``applied`` numerically."""
    try:
        arr = np.asarray(sent, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return False
    # np.allclose's tolerances, without its generality: this runs for every drag pose.
    return arr.shape == applied.shape and bool(
        (np.abs(arr - applied) <= 1e-12 + 1e-5 * np.abs(applied)).all())


def add_operator_button(view: Host, gui: viser.GuiApi, label: str, icon: viser.IconName,
                        action: Callable[[], object], *, refresh: bool = True,
                        **kwargs: Any) -> viser.GuiButtonHandle:
    """A button that runs ``action`` when the operator clicks it (then, with
    ``refresh``, re-evaluates every client's inputs)."""
    button = gui.add_button(label, icon=icon, **kwargs)

    @button.on_click
    def _(event: viser.GuiEvent) -> None:
        if view.is_operator(event):
            action()
            if refresh:
                view.app.refresh_roles()

    return button
