"""The controls of one browser tab, and how they follow the loop.

Inputs act only if this client is the operator (:class:`~mmteleop.runtime.OperatorSeat`);
every other browser watches, with disabled inputs that the server ignores anyway.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import viser

from mmteleop.runtime import LatestOnly, LoopStatus
from mmteleop.weighting import activation_shares

from ._viser_fanout import force_transform_pose, set_quietly
from .camera import BODY, add_follow_toggle, framing_points
from .controls import Bound, Page, Role, Shown
from .controls._host import add_operator_button
from .controls.compare import CompareControls
from .controls.demos import add_demos_folder, episode_key, refresh_demos
from .controls.operator import add_release_button, add_take_button, add_token_input
from .controls.record import (
    add_download_button,
    add_export_html_button,
    add_file_name,
    start_recording,
    stop_recording,
)
from .controls.robot import add_robot_folder
from .controls.target import (
    add_eps_slider,
    add_eps_source,
    add_gizmo,
    add_gizmo_mode,
    add_rpy_input,
    add_snap_button,
    add_target_input,
    gizmo_wxyz,
    show_orientation,
    vec3,
)
from .devices import DeviceChannel
from .page import HOME_CAMERA, home_direction
from .status import (
    activation_text,
    reach_text,
    recording_text,
    role_text,
    scenario_text,
    sections_text,
    shares_percent,
    stats_text,
    watching_text,
)

logger = logging.getLogger(__name__)


class ClientView:
    """The controls of one browser tab; inputs act only if this client is the operator.

    Args:
        app: The live app (its loop, seat, access check and recordings).
        client: The browser.
    """

    def __init__(self, app: Page, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.id = client.client_id
        self.shown = Shown(app.loop)
        self.bound: list[Bound] = []
        """The controls that show a loop value, or are enabled by a rule of their own."""
        self.requests = LatestOnly(app.loop.submit, logger,
                                   allowed=lambda: app.seat.is_operator(self.id),
                                   dispatch=app.on_loop)
        """This browser's requests to the loop: never waited for (issue 23)."""
        self.gizmo = add_gizmo(self, client)
        g = client.gui
        self.follow = add_follow_toggle(client, order=0.5, home=home_direction(),
                                        initial=HOME_CAMERA)
        with g.add_folder("Operator", order=1):
            self.role_md = g.add_markdown("…")
            self.token_in = add_token_input(g, app.access.required)
            self.take_btn = add_take_button(self, g)
            self.release_btn = add_release_button(self, g)
        with g.add_folder("Target and ε", order=2):
            self.eps = add_eps_slider(self, g)
            self.eps_source = add_eps_source(self, g)
            names = list(getattr(app, "section_names", ("platform", "arm")))
            self.section_names = names
            self.section_bars: list[Any] = []
            self.activation_md: Any
            if len(names) == 2:  # the work split in one line and a two-colour bar
                self.activation_md = g.add_html("")
            else:  # one share bar per section, in chain order (docs/robots.md)
                self.activation_md = g.add_markdown("")
                colors = list(getattr(app, "section_gui_colors", ()))
                self.section_bars = [
                    g.add_progress_bar(100.0 if i == 0 else 0.0, color=c)  # type: ignore[arg-type]
                    for i, c in enumerate(colors)]
            self.target = add_target_input(self, g)
            self.gizmo_mode = add_gizmo_mode(self, g)
            self.rpy = add_rpy_input(self, g)  # shown in Rotate mode
            self.snap_btn = add_snap_button(self, g)
            self.reach_md = g.add_markdown("", visible=False)
        self.devices = DeviceChannel(
            self, client, g, app.input_map,
            episode_action=None if app.demos is None else lambda a: episode_key(self, a))
        self.robot = add_robot_folder(self, g)
        self._add_record_folder(g)
        self.demos = add_demos_folder(self, g) if app.demos is not None else None
        self.compare = CompareControls(self, g, order=4.5)
        with g.add_folder("Loop", order=5, expand_by_default=True):
            self.stats_md = g.add_markdown("")
        self.refresh_role()

    def _add_record_folder(self, g: viser.GuiApi) -> None:
        # Right under Target and ε: start, stop, status and download stay in view
        # without scrolling at 1280 x 720.
        with g.add_folder("Record", order=3):
            self.file_name = add_file_name(g)
            self.rec_start = add_operator_button(
                self, g, "Start recording", viser.Icon.PLAYER_RECORD,
                lambda: start_recording(self), refresh=False, color="red")
            self.rec_stop = add_operator_button(
                self, g, "Stop recording", viser.Icon.PLAYER_STOP,
                lambda: stop_recording(self), refresh=False)
            self.rec_md = g.add_markdown("Not recording.")
            self.download_btn = add_download_button(self, g)
            self.export_html_btn = add_export_html_button(self, g)

    # ------------------------------------------------------------ helpers of the controls

    def is_operator(self, event: Any) -> bool:
        """True if the event comes from this client while it operates; else notify."""
        if event.client is None:  # our own programmatic update
            return False
        seat = self.app.seat
        if seat.is_operator(event.client.client_id):
            return True
        self.notify("Watching only", watching_text(seat.free, seat.operator), color="yellow")
        return False

    def notify(self, title: str, body: str, color: Any = "red") -> None:
        """Pop a short notification in this browser."""
        try:
            self.client.add_notification(title, body, auto_close_seconds=4.0, color=color)
        except Exception:  # pragma: no cover - the client left
            logger.debug("notification to client %s failed", self.id)

    def bind(self, control: Bound) -> None:
        """Keep ``control``'s widget showing its loop value, enabled by its rule."""
        self.bound.append(control)

    def rejected(self, what: str, exc: Exception) -> None:
        """Say that ``what`` was invalid and the previous value is kept."""
        self.notify(f"Invalid {what}", f"{exc}; kept the previous value.")

    def force_gizmo_pose(self, p: np.ndarray, q: np.ndarray) -> None:
        """Put the gizmo at target pose ``(p, q)`` (world-aligned in *Move* mode) and push
        it to the browser even if viser believes it is there already (a client may have
        stored junk: wrong length, strings)."""
        force_transform_pose(self.gizmo, p, gizmo_wxyz(self.shown.gizmo_mode, q))

    def show_target(self, p: np.ndarray, q: np.ndarray, *, force: bool = False) -> None:
        """Show the target pose ``p`` (3,) [m], ``q`` (4,) wxyz in the box and the gizmo
        (only if it moved by more than 1e-9, unless ``force``)."""
        shown = self.shown
        if (  # a plain max: this runs for every browser
            not force
            and float(np.max(np.abs(np.asarray(p, dtype=float) - shown.p))) <= 1e-9
            and float(np.max(np.abs(np.asarray(q, dtype=float) - shown.q))) <= 1e-9
        ):
            return
        shown.p, shown.q = np.array(p, float), np.array(q, float)
        # Quietly: the box's echo of a change no browser made was a message and a task
        # per viewer for nothing (issue 24).
        set_quietly(self.target, vec3(np.round(np.asarray(p, dtype=float), 4)))
        show_orientation(self, q)
        self.force_gizmo_pose(p, q)

    def _set_md(self, key: str, handle: viser.GuiMarkdownHandle | viser.GuiHtmlHandle,
                text: str) -> None:
        if self.shown.text.get(key) != text:
            self.shown.text[key] = text
            handle.content = text

    # ------------------------------------------------------------ display-thread updates

    def refresh_role(self, status: LoopStatus | None = None) -> None:
        """Enable or disable inputs after a change of operator, pause or scenario
        (``status``: the loop's, if just read)."""
        seat = self.app.seat
        op = seat.is_operator(self.id)
        status = status or self.app.loop.status()
        scen, recording, paused, eps_source = (
            status.scenario_active, status.recording, status.paused, status.eps_source)
        role: tuple[Any, ...] = (op, scen, recording, paused, seat.free, eps_source,
                                 seat.operator)
        if role == self.shown.role:
            return
        self.shown.role = role
        required = self.app.access.required
        self._set_md("role", self.role_md, role_text(op, seat.free, required, seat.operator))
        self.take_btn.visible = not op
        self.take_btn.disabled = not seat.free
        self.token_in.visible = required and not op
        self.token_in.disabled = not seat.free
        self.release_btn.visible = op
        self._enable_inputs(op, scen, recording, paused, eps_source)

    def _enable_inputs(self, op: bool, scen: bool, recording: bool, paused: bool,
                       eps_source: str) -> None:
        role = Role(op, scen, recording, paused, eps_source)
        for control in self.bound:
            control.handle.disabled = not control.enabled(role)
        h: Any
        for h in (self.target, self.rpy, self.snap_btn):
            h.disabled = (not op) or scen
        self.eps.disabled = (not op) or scen or eps_source != "manual"
        self.file_name.disabled = not op
        self.compare.enable(op)
        self.rec_start.disabled = (not op) or recording
        self.rec_stop.disabled = (not op) or not recording
        self.gizmo.visible = op and not scen
        self.robot.show_role(role)

    def sync(self, activation: tuple[float, ...], status_due: bool,
             status: LoopStatus | None = None) -> None:
        """Show the loop's current values (the loop may change them: hold, scenario);
        ``status``: the loop's, as the frame read it."""
        loop, shown = self.app.loop, self.shown
        status = status or loop.status()
        cmd = status.command
        self.refresh_role(status)
        latest = loop.latest
        self.follow.update(*framing_points(latest.base, latest.p_world_ee, cmd.p_world_target,
                                           getattr(getattr(self.app, "scene", None), "body", BODY)),
                           busy=shown.dragging)
        # With an automatic source the slider shows the live (read-only) value.
        eps = cmd.eps if status.eps_source == "manual" else round(float(latest.eps), 2)
        followed = tuple((f, f.read(status)) for f in self.bound if f.read is not None)
        values = (cmd, eps, followed, (float(status.gains.kp), float(status.gains.ko)))
        if self._values_differ(*values):  # written where the inputs' handlers run
            self.app.on_loop(lambda: self._show_values(*values))
        self._sync_activation(activation)
        if status_due:
            self._sync_status(status)

    def _values_differ(self, cmd: Any, eps: float, followed: tuple[tuple[Bound, Any], ...],
                       gains: tuple[float, float]) -> bool:
        shown = self.shown
        return bool(
            shown.box_stale or eps != shown.eps
            or any(f.handle.value != value for f, value in followed)
            or cmd.v_y != shown.v_y
            or (gains != shown.gains and not self.app.seat.is_operator(self.id))
            or float(np.max(np.abs(np.asarray(cmd.p_world_target, float) - shown.p))) > 1e-9
            or float(np.max(np.abs(np.asarray(cmd.q_world_target, float) - shown.q))) > 1e-9)

    def _show_values(self, cmd: Any, eps: float, followed: tuple[tuple[Bound, Any], ...],
                     gains: tuple[float, float]) -> None:
        """Show the loop's values (on viser's event loop; a control whose own request
        is still out shows its answer when it comes instead)."""
        with self.client.atomic():  # one wake-up of viser's loop, not one per value
            shown, busy = self.shown, self.requests.busy
            if not busy("target") and not busy("orientation"):
                if shown.box_stale:  # a drag's last answer left the box behind
                    shown.box_stale = False
                    self.target.value = vec3(shown.p)
                    show_orientation(self, shown.q)
                self.show_target(cmd.p_world_target, cmd.q_world_target)
            if eps != shown.eps and not busy("eps"):
                shown.eps = float(eps)
                self.eps.value = shown.eps
            for control, value in followed:
                if control.handle.value != value and not busy(control.key):
                    control.handle.value = value
            if cmd.v_y != shown.v_y and not busy("slip"):
                shown.v_y = float(cmd.v_y)
                self.robot.v_y.value = shown.v_y
            if gains != shown.gains and not self.app.seat.is_operator(self.id):
                shown.gains = gains
                self.robot.kp.value, self.robot.ko.value = gains

    def _sync_activation(self, activation: tuple[float, ...]) -> None:
        if not self.section_bars:
            a = (float(activation[0]), float(activation[-1]))
            self._set_md("act", self.activation_md, activation_text(activation_shares(a), a))
            return
        percents = shares_percent(activation)
        key = "/".join(f"{a:.2f}" for a in activation)
        if self.shown.text.get("act") != key:
            self.shown.text["act"] = key
            self.activation_md.content = sections_text(self.section_names, activation)
            for bar, p in zip(self.section_bars, percents):
                bar.value = float(p)

    def _sync_status(self, status: LoopStatus) -> None:
        """The slower status lines: reach, scenario, recording, loop statistics."""
        loop, app = self.app.loop, self.app
        reach = app.reach
        show = reach is not None and reach.out_of_reach and not status.paused
        self.reach_md.visible = show
        if show and reach is not None:
            self._set_md("reach", self.reach_md, reach_text(reach))
        prog = status.scenario_progress
        self.robot.scenario_md.visible = prog is not None
        if prog is not None:
            self._set_md("scen", self.robot.scenario_md, scenario_text(*prog))
        self.compare.sync()
        st = status.recording_status
        self._set_md("rec", self.rec_md, recording_text(st))
        if self.demos is not None and app.demos is not None:
            live = st is not None and st.active and app.demos.recording
            refresh_demos(self, self.demos, app.seat.is_operator(self.id),
                          st.elapsed if live and st is not None else None)
        running = getattr(loop, "gone", None) is None  # (a dead loop's last word stays)
        self.download_btn.disabled = app.last_recording is None or (
            running and st is not None and st.active and app.last_recording == st.path
        )
        latest = loop.latest
        self._set_md("stats", self.stats_md, stats_text(
            app.loop_stats(), latest.t, status.paused, app.viewer_count(), loop.scheduling,
            loop.last_error))
