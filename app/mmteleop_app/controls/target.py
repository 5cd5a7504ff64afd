"""The Target and ε folder: ε and its source, the target box, the gizmo and its mode,
*Snap*.

The gizmo has two modes. *Move* (the default): arrows and planes along the world axes,
so that dragging the red arrow changes only the target's x; the orientation is kept.
*Rotate*: rings in the target's own frame; the position is kept. In *Rotate* mode the
*Roll, pitch, yaw [°]* boxes show the target's orientation (as the gizmo turns it) and
set it numerically: ZYX intrinsic angles in the world frame,
``R = Rz(yaw) Ry(pitch) Rx(roll)`` (:func:`mmteleop.quaternion.quat_from_rpy`).
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future
from typing import Any

import numpy as np
import viser

from mmteleop.quaternion import quat_from_rpy, rpy_from_quat
from mmteleop.runtime import EPS_SOURCES
from mmteleop.runtime.commands import SetEps, SetEpsSource, SetTarget

from .._viser_fanout import set_quietly
from ._host import Bound, Host, same_vector, vec3

GIZMO_MODES = ("Move", "Rotate")
"""The gizmo's modes: world-aligned translation, rotation in the target's frame."""
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
BOX_PERIOD = 0.05
"""During a drag the target box shows the applied position at most this often [s]
(a flood of poses must not become a flood of box updates); at the drag's end, always."""


def gizmo_wxyz(mode: str, q: np.ndarray) -> np.ndarray:
    """The gizmo's orientation for target orientation ``q`` (4,) wxyz: the world's in
    *Move* (world-aligned arrows), the target's in *Rotate*."""
    return np.asarray(q, dtype=float) if mode == "Rotate" else IDENTITY


RPY_LIMITS = (180.0, 90.0, 180.0)
"""The *Roll, pitch, yaw* boxes' ranges [°]: roll and yaw within ±180, pitch within ±90
(every orientation has angles there); a typed value beyond is clamped, with a notice."""
RPY_TITLE = "Orientation kept within range"
"""The title of the notice that typed angles were clamped to :data:`RPY_LIMITS`."""


def rpy_degrees(q: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw [°] of orientation ``q`` (4,) wxyz, to 0.1° (what the boxes show;
    -0 shown as 0)."""
    r, p, y = (round(math.degrees(a), 1) + 0.0 for a in rpy_from_quat(q))
    return (r, p, y)


def same_angles(a: Any, b: Any, tol: float = 0.05) -> bool:
    """True if the angle triples ``a`` and ``b`` [°] agree within ``tol`` (a full turn
    apart counts as the same: 180 and -180)."""
    try:
        d = np.asarray(a, dtype=float).reshape(3) - np.asarray(b, dtype=float).reshape(3)
    except (TypeError, ValueError):
        return False
    return bool(np.all(np.abs((d + 180.0) % 360.0 - 180.0) <= tol))


def show_orientation(view: Host, q: np.ndarray) -> None:
    """Show orientation ``q`` (4,) wxyz in the *Roll, pitch, yaw* boxes (if it differs)."""
    rpy = rpy_degrees(q)
    if not same_angles(rpy, view.rpy.value):
        set_quietly(view.rpy, rpy)  # no echo of our own change (issue 24)


def add_eps_slider(view: Host, gui: viser.GuiApi) -> viser.GuiSliderHandle[float]:
    """The ε slider (eqs. 9-11): set by the operator while the ε source is manual. Its
    label and marks name the robot's sections where each alone does the work
    (``app.eps_marks``, :func:`mmteleop_app.page_robot.eps_marks`)."""
    from ..page_robot import eps_label

    named = tuple(getattr(view.app, "eps_marks", ((0.0, "platform"), (1.0, "arm"))))
    marks = (named[0], (0.5, "0.5"), named[1]) if len(named) == 2 else named
    slider = gui.add_slider(
        eps_label(named), min=0.0, max=1.0, step=0.01,
        initial_value=view.shown.eps,
        marks=marks,
        # No hint: its label says it, and a tooltip here lingered over the Operator
        # folder's buttons just above (issue 16).
    )

    # Async: run in order on viser's event loop, and return at once (the answer comes
    # later: the loop never holds up the page, issue 23).
    @slider.on_update
    async def _(event: viser.GuiEvent) -> None:
        loop, shown = view.app.loop, view.shown
        if not view.is_operator(event):
            slider.value = shown.eps
            return
        source = loop.status().eps_source
        if source != "manual":  # the policy sets eps; the box only shows it
            view.notify("ε is automatic", f"ε source is “{source}”; choose "
                        "“manual” to set it.", color="yellow")
            slider.value = shown.eps
            return

        def answered(fut: Future[Any], latest: bool) -> None:
            try:
                applied = float(fut.result())
            except Exception as exc:
                view.rejected("ε", exc)
                applied = float(loop.status().command.eps)
            if latest:  # an older answer would overwrite a newer value
                shown.eps = applied
                if slider.value != applied:
                    slider.value = applied

        view.requests.send("eps", SetEps(slider.value), answered=answered)

    return slider


def add_eps_source(view: Host, gui: viser.GuiApi) -> viser.GuiDropdownHandle[str]:
    """Who sets ε: the slider, or one of the loop's policies."""
    loop = view.app.loop
    dropdown = gui.add_dropdown(
        "ε source", options=EPS_SOURCES, initial_value=loop.status().eps_source,
        hint="manual: the slider; reach: far targets to the platform, near ones to "
        "the arm; manipulability: towards the platform as the arm nears a singularity.",
    )

    @dropdown.on_update
    async def _(event: viser.GuiEvent) -> None:
        if not view.is_operator(event):
            dropdown.value = loop.status().eps_source
            return

        def answered(fut: Future[Any], latest: bool) -> None:
            try:
                fut.result()
            except Exception as exc:
                view.rejected("ε source", exc)
                if latest:
                    dropdown.value = loop.status().eps_source
            view.shown.role = None  # re-evaluate which inputs are enabled
            view.refresh_role()

        view.requests.send("eps_source", SetEpsSource(dropdown.value), answered=answered)

    view.bind(Bound("eps_source", dropdown, lambda status: status.eps_source,
                       lambda role: role.drives))
    return dropdown


def add_target_input(view: Host, gui: viser.GuiApi) -> viser.GuiVector3Handle:
    """The *Target [m]* box: the desired end-effector position ``x_rd`` (world)."""
    limits = view.app.loop.status().limits
    box = gui.add_vector3(
        "Target [m]", initial_value=np.round(view.shown.p, 3),
        min=limits.target_min, max=limits.target_max, step=0.01,
        hint="Desired end-effector position x_rd (world). Drag the gizmo for pose.",
    )

    @box.on_update
    async def _(event: viser.GuiEvent) -> None:
        shown = view.shown
        if not view.is_operator(event):
            box.value = tuple(shown.p)
            return
        typed = box.value

        def answered(fut: Future[Any], latest: bool) -> None:
            p, q = _pose_answer(view, fut, "target")
            if not latest:
                return
            # Push back only what differs from what was typed (clamped or rejected):
            # echoing the typed value would race the user's edit of the next field.
            shown.p, shown.q = p.copy(), q.copy()
            view.force_gizmo_pose(p, q)
            if not same_vector(p, box.value):
                box.value = vec3(p)
            if not same_vector(p, typed) and np.all(np.isfinite(np.asarray(typed, float))):
                tell_leash(view, p)

        view.requests.send("target", SetTarget(typed), answered=answered)

    return box


def add_rpy_input(view: Host, gui: viser.GuiApi) -> viser.GuiVector3Handle:
    """The *Roll, pitch, yaw [°]* boxes (shown in *Rotate* mode): the target orientation
    as ZYX intrinsic angles in the world frame (the module's docstring). What is typed is
    clamped to :data:`RPY_LIMITS` (one notice) and sent as the orientation alone (the
    position stays what it is)."""
    box = gui.add_vector3(
        "Roll, pitch, yaw [°]", initial_value=rpy_degrees(view.shown.q), step=0.1,
        visible=False,
        hint="Target orientation in degrees, world frame: turn by yaw about z, then by "
        "pitch about the new y, then by roll about the newest x (ZYX). Roll and yaw "
        "within ±180°, pitch within ±90°.",
    )

    @box.on_update
    async def _(event: viser.GuiEvent) -> None:
        shown = view.shown
        if not view.is_operator(event):
            box.value = rpy_degrees(shown.q)
            return
        try:
            typed = np.asarray(box.value, dtype=float).reshape(3)
            if not np.all(np.isfinite(typed)):
                raise ValueError("angles must be finite numbers")
        except (TypeError, ValueError) as exc:
            view.rejected("orientation", exc)
            box.value = rpy_degrees(shown.q)
            return
        lim = np.array(RPY_LIMITS)
        angles = np.clip(typed, -lim, lim)
        if not np.array_equal(angles, typed):
            r, p, y = (float(a) for a in angles)
            view.notify(RPY_TITLE, f"Roll and yaw stay within ±180°, pitch within ±90°; "
                        f"set to ({r:g}, {p:g}, {y:g})°.", color="yellow")
        q_new = quat_from_rpy(*(float(a) for a in np.radians(angles)))

        def answered(fut: Future[Any], latest: bool) -> None:
            p, q = _pose_answer(view, fut, "orientation")
            if not latest:
                return
            shown.p, shown.q = p.copy(), q.copy()
            view.force_gizmo_pose(p, q)
            if not same_angles(rpy_degrees(q), box.value):  # clamped, or angles of gimbal lock
                box.value = rpy_degrees(q)

        view.requests.send("orientation", SetTarget(None, q_new), answered=answered)

    return box


LEASH_TITLE = "Target kept within reach"
"""The title of the notice that a target was moved into its leash."""


def tell_leash(view: Host, p: np.ndarray) -> None:
    """One short notice: the target was kept within its workspace, at ``p`` (3,) [m]."""
    leash = view.app.loop.status().limits.leash
    x, y, z = vec3(p)
    view.notify(LEASH_TITLE, f"Targets stay {leash.describe()}; set to "
                f"({x:.2f}, {y:.2f}, {z:.2f}) m.", color="yellow")


def _pose_answer(view: Host, fut: Future[Any], what: str) -> tuple[np.ndarray, np.ndarray]:
    """The target pose a ``set_target`` request applied, or (refused: said so) the
    loop's current one."""
    try:
        p, q = fut.result()
        return np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    except Exception as exc:
        view.rejected(what, exc)
        cmd = view.app.loop.status().command
        return np.asarray(cmd.p_world_target, float), np.asarray(cmd.q_world_target, float)


def _apply_gizmo_pose(view: Host) -> None:
    """The operator dragged the gizmo: ask for its position (*Move*, clamped) or its
    orientation (*Rotate*, normalised) as the target; the answer is shown when it comes
    (at most one pose waits: the newest)."""
    shown, gizmo = view.shown, view.gizmo
    sent_p, sent_q = gizmo.position, gizmo.wxyz  # anything a client sent
    mode = shown.gizmo_mode
    # Rotate sends no position: a position typed just before is never undone by it.
    args: tuple[Any, ...] = (None, sent_q) if mode == "Rotate" else (sent_p,)

    def answered(fut: Future[Any], latest: bool) -> None:
        p, q = _pose_answer(view, fut, "target pose")
        if not latest:
            return
        shown.p, shown.q = p.copy(), q.copy()
        now = time.monotonic()
        if not shown.dragging or now - shown.box_at >= BOX_PERIOD:  # the box follows
            shown.box_at, shown.box_stale = now, False
            view.target.value = vec3(p)
            show_orientation(view, q)
        else:  # the display thread writes it soon (ClientView.sync)
            shown.box_stale = True
        if not (same_vector(p, gizmo.position)
                and same_vector(gizmo_wxyz(shown.gizmo_mode, q), gizmo.wxyz)):
            # Clamped, normalised or rejected: show the pose actually applied.
            view.force_gizmo_pose(p, q)
        if mode != "Rotate" and not shown.told_leash and not same_vector(p, sent_p):
            shown.told_leash = True  # once per drag
            tell_leash(view, p)

    view.requests.send("target", SetTarget(*args), answered=answered)


def add_gizmo(view: Host, client: viser.ClientHandle) -> viser.TransformControlsHandle:
    """The target gizmo (this browser only), shown to the operator."""
    gizmo = client.scene.add_transform_controls(
        "/target_gizmo", scale=0.35, line_width=3.0, depth_test=False,
        disable_rotations=True,  # Move: world-aligned arrows and planes
        position=tuple(view.shown.p), wxyz=tuple(IDENTITY), visible=False,
    )

    # Async (awaited in order on the event loop) so the phases arrive in order; only
    # poses during a drag count: the client may echo poses the server pushed.
    @gizmo.on_update
    async def _(event: viser.TransformControlsEvent) -> None:
        shown = view.shown
        if event.client is None:
            return
        if event.phase == "start":  # carries no new pose: nothing to apply yet
            shown.dragging = True
            shown.told_leash = False
            return
        if not shown.dragging:
            return
        if event.phase == "end":
            shown.dragging = False
        if not view.app.seat.is_operator(event.client.client_id):
            view.force_gizmo_pose(shown.p, shown.q)
            return
        _apply_gizmo_pose(view)

    return gizmo


def add_snap_button(view: Host, gui: viser.GuiApi) -> viser.GuiButtonHandle:
    """*Snap target to end effector*: the target becomes the current pose."""
    button = gui.add_button("Snap target to end effector", icon=viser.Icon.TARGET)

    @button.on_click
    def _(event: viser.GuiEvent) -> None:
        if view.is_operator(event):
            s = view.app.loop.latest

            def answered(fut: Future[Any], latest: bool) -> None:
                p, q = _pose_answer(view, fut, "target")
                if latest:
                    view.show_target(p, q, force=True)

            view.requests.send("target", SetTarget(s.p_world_ee, s.q_world_ee), answered=answered)

    return button


def set_gizmo_mode(view: Host, mode: str) -> None:
    """Switch the gizmo to ``mode`` (one of :data:`GIZMO_MODES`; anything else: Move)."""
    mode = mode if mode in GIZMO_MODES else "Move"
    view.shown.gizmo_mode = mode
    gizmo = view.gizmo
    gizmo.disable_rotations = mode != "Rotate"
    gizmo.disable_axes = gizmo.disable_sliders = mode == "Rotate"
    view.rpy.visible = mode == "Rotate"
    view.force_gizmo_pose(view.shown.p, view.shown.q)


def add_gizmo_mode(view: Host, gui: viser.GuiApi) -> viser.GuiDropdownHandle[str]:
    """*Gizmo: Move | Rotate* (this browser only; anybody may switch their own). A
    dropdown, not buttons: it shows which mode is on."""
    dropdown = gui.add_dropdown(
        "Gizmo", GIZMO_MODES, initial_value=GIZMO_MODES[0],
        hint="Move: arrows and planes along the world axes (x red, y green, z blue). "
        "Rotate: rings in the target's frame.",
    )

    @dropdown.on_update
    def _(event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        set_gizmo_mode(view, str(dropdown.value))
        if dropdown.value != view.shown.gizmo_mode:  # not one of ours: show the mode
            dropdown.value = view.shown.gizmo_mode

    return dropdown
