"""The page's master devices: the browser's gamepad, keyboard or phone page drive the
target.

Each browser gets a hidden *device channel* (a viser text input in a floating panel of
its own, hidden by CSS) that its device script (:mod:`mmteleop_app.device_js`) writes the raw
device state into. Its handler, on viser's event loop, never waits for the loop:

1. parses the state (:func:`~mmteleop.runtime.device_state.parse_device_state`; bad
   input is one rate-limited log line);
2. ignores it unless this browser operates — a viewer's device is ignored and the
   viewer told why (once per :data:`TELL_EVERY` seconds);
3. maps it (:class:`~mmteleop.runtime.input_map.InputMap`, ``serve --input-map``) to a
   :class:`~mmteleop.runtime.master.MasterSample` and integrates it
   (:class:`~mmteleop.runtime.master.MasterIntegrator`) in the frame of this browser's
   camera, on the loop's own leash;
4. posts the new target and ε (``Host.requests``, a LatestOnly: one out per key, the
   newest waiting; the target on the box's and gizmo's key, only while it is idle:
   :data:`DEVICE_KEY`) and returns.

With ``serve --collect`` it also takes the episode actions' presses (their counts in
the state: :func:`~mmteleop.runtime.device_state.new_presses`) and hands each to
``episode_action`` (which posts it and returns), the operator's only: a viewer's
presses are counted and dropped.

The gizmo and the boxes show the moving target: the display thread shows the loop's
command as for any other change. A *Device* folder says which device is active, and
its *Device help* button opens the mapping.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np
import viser

from mmteleop.exceptions import InputError
from mmteleop.quaternion import matrix_from_quat
from mmteleop.runtime.commands import NoteMasterRaw, SetEps, SetTarget
from mmteleop.runtime.device_state import (
    DeviceState,
    device_sample,
    new_presses,
    parse_device_state,
)
from mmteleop.runtime.input_map import InputMap, episode_help_rows
from mmteleop.runtime.master import MasterInput, MasterIntegrator, MasterSettings, MasterStep
from mmteleop.runtime.master_feed import MasterFeed
from mmteleop.runtime.ratelog import RateLimitedLog

from .controls import Host
from .device_js import device_js
from .device_settings import SpeedBoxes
from .phone_js import phone_js

logger = logging.getLogger(__name__)

TELL_EVERY = 10.0
"""A viewer whose device is ignored is told so at most this often [s]."""
LATENCIES = 2000
"""Device-to-loop latencies kept per browser (for the bench and the tests)."""
CHANNEL_LABEL = "mmteleop device channel"
"""The hidden text input's label (the script finds it by its viser id)."""
DEVICE_KEY = "target"
"""The devices' target requests go out on the key of the page's target box, gizmo and
*Snap*: one queue, applied in the order sent, so that a device's value never lands after
a box or gizmo value sent later; and a device sends only while that key is idle, so that
it never replaces a box or gizmo value waiting there."""
OTHER_TARGET_KEYS = ("orientation", "reset")
"""The page's other request keys that move the target (the angles, a reset): while one
is on its way, the device waits for it too."""


def camera_axes(client: viser.ClientHandle) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The browser's view direction and screen-up (3,) each, world frame (viser's camera
    is OpenCV's: looks along +z, up is -y); ``(None, None)`` before it is known."""
    try:
        rot = matrix_from_quat(np.asarray(client.camera.wxyz, dtype=float))
    except Exception:  # no camera message yet (viser asserts), or a client gone
        return None, None
    return rot[:, 2], -rot[:, 1]


def help_markdown(input_map: InputMap, episodes: bool = False,
                  settings: MasterSettings | None = None) -> str:
    """The help overlay: the devices' mappings, and the rules (with ``episodes``, the
    episode actions' keys too; ``settings``: the speeds in force, default the map's)."""
    s = settings or input_map.settings
    lines = ["Velocity mode: what you hold moves the target, in the view of **your "
             "camera** (forward = where the camera looks, on the floor). Release the "
             "dead-man and the target holds.", "",
             "| | gamepad | keyboard |", "|---|---|---|"]
    pad = dict(input_map.gamepad.help_rows())
    keys = dict(input_map.keyboard.help_rows())
    for what in dict.fromkeys([*pad, *keys]):
        lines.append(f"| {what} | {pad.get(what, '–')} | {keys.get(what, '–')} |")
    lines += space_help_rows(input_map)
    lines += ["", f"Full deflection: {s.speed:g} m/s, {s.rotation_rate:g} rad/s, ε "
              f"{s.eps_rate:g}/s; dead zone {s.dead_zone:g}. The target stays within "
              "reach (its leash). Only the operator's devices count; a hidden tab "
              f"releases the dead-man. Mapping: {input_map.source}.", "",
              "**Phone:** open this page as `/?phone=1` (https or localhost). Hold "
              "*DRIVE*; the pad moves on the floor as you look, the strip up and down, "
              "tilting and turning the phone turns the target (relative to the press), "
              "the slider sets ε."]
    if episodes:
        lines += ["", "Demonstrations (Shift: a key alone does nothing):", "",
                  "| episode | gamepad | keyboard |", "|---|---|---|"]
        lines += [f"| {w} | {pad_how} | {key_how} |" for w, pad_how, key_how in
                  episode_help_rows()]
    return "\n".join(lines)


def space_help_rows(input_map: InputMap) -> list[str]:
    """The help's SpaceMouse table (Gamepad API, non-standard mapping)."""
    rows = ["", "SpaceMouse (3Dconnexion, through the Gamepad API; not tried on "
            "hardware):", "", "| | SpaceMouse |", "|---|---|"]
    return rows + [f"| {what} | {how} |" for what, how in input_map.spacemouse.help_rows()]


def status_line(device: str | None, state: DeviceState | None, engaged: bool,
                input_map: InputMap) -> str:
    """The *Device* folder's line: which device is active and what it does."""
    keys = " ".join(k for _, k in input_map.keyboard.help_rows()[1:4])  # (0: the dead-man)
    if state is not None and state.hidden:
        return "**Device:** tab hidden — dead-man released, the target holds."
    if device == "gamepad" and state is not None and state.gamepad_id is not None:
        dead = dict(input_map.gamepad.help_rows()).get("dead-man (hold to drive)", "–")
        return (f"**Device:** gamepad *{state.gamepad_id}* — "
                f"{'driving' if engaged else f'hold {dead} to drive'}.")
    if device == "spacemouse" and state is not None and state.space_id is not None:
        return (f"**Device:** SpaceMouse *{state.space_id}* — "
                f"{'driving' if engaged else 'push or turn the cap to drive'}.")
    if device == "keyboard":
        return f"**Device:** keyboard — {'driving' if engaged else 'keys released'}."
    if device == "phone":
        return f"**Device:** phone — {'driving' if engaged else 'hold DRIVE to drive'}."
    return (f"**Device:** none yet. Keyboard: {keys} … (click the scene first); "
            "gamepad: press a button.")


def _raw_pad(state: DeviceState, device: str | None) -> tuple[Any, ...]:
    """``(id, axes, buttons)`` of the device that ``device`` names, for ``/master/raw``:
    the SpaceMouse's or the phone's when it drives (the phone: its pad and strip, then its
    orientation angles [deg]; its dead-man as the one button), else the gamepad's."""
    if device == "spacemouse":
        return state.space_id, state.space_axes, state.space_buttons
    if device == "phone" and state.phone is not None:
        ph = state.phone
        return "phone", ph.velocity + (ph.angles or ()), (float(ph.deadman),)
    return state.gamepad_id, state.axes, state.buttons


class DeviceChannel:
    """One browser's devices (see the module docstring).

    Args:
        view: The browser's controls.
        client: The browser.
        gui: Where the *Device* folder goes.
        input_map: The mapping and the integrator's settings.
        episode_action: With ``serve --collect``: called with each episode action the
            operator presses (``"start"``, ``"success"``, ...), on viser's event loop;
            it must not wait.
    """

    def __init__(self, view: Host, client: viser.ClientHandle, gui: viser.GuiApi,
                 input_map: InputMap, order: float = 3.5,
                 episode_action: Callable[[str], None] | None = None) -> None:
        self.view, self.client, self.map = view, client, input_map
        self.episode_action = episode_action
        self.presses: tuple[int, ...] = ()
        """The episode actions' press counts last received."""
        limits = view.app.loop.status().limits
        self.integrator = MasterIntegrator(input_map.settings, limits.leash,
                                           (limits.target_min, limits.target_max))
        self.active: str | None = None
        """The device that drove last (``"gamepad"``, ``"spacemouse"``, ``"keyboard"``), or
        None."""
        self.state: DeviceState | None = None
        self.latencies: deque[float] = deque(maxlen=LATENCIES)
        """Device read (the browser's ``Date.now()``) to the loop's answer [ms]."""
        self.received = 0
        """Messages of this browser's device script received (valid ones)."""
        self.ignored = 0
        """Of them, ignored because this browser did not operate."""
        self._told = -TELL_EVERY
        self._applied: tuple[np.ndarray, np.ndarray] | None = None
        self._own = False
        """True while this channel's own target request is on its way."""
        self._log = RateLimitedLog(logger)
        panel = client.gui.add_panel()
        with panel.add_tab("device channel"):
            self.channel = client.gui.add_text(CHANNEL_LABEL, initial_value="")
        panel.float(x=-1, y=-1, width=10, height=10)
        uuid = self.channel._impl.uuid
        episodes = episode_action is not None
        # After Record (which must stay in view at 1280 x 720), before Robot.
        with gui.add_folder("Device", order=order):
            self.status_md = gui.add_markdown(status_line(None, None, False, input_map))
            help_btn = gui.add_button("Device help", icon=viser.Icon.HELP)
            self.speed_boxes = SpeedBoxes(view, gui, self.integrator)
            gui.add_html(
                f"<style>.mantine-Paper-root:has(label[for=\"{uuid}\"])"
                "{display:none !important}</style>"
                f'<img src="data:," alt="" style="display:none" '
                f'onerror="{device_js(uuid, input_map.keyboard.sources(), episodes)}">'
                f'<img src="data:," alt="" style="display:none" onerror="{phone_js()}">')
        self._status = ""

        @help_btn.on_click
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self.show_help(event.client)

        @self.channel.on_update
        async def _(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self.receive(str(self.channel.value), time.monotonic())

    def show_help(self, client: viser.ClientHandle) -> None:
        """The help overlay: a modal with the mapping."""
        with client.gui.add_modal("Drive with a gamepad, a SpaceMouse, the keyboard or a phone"
                                  ) as modal:
            client.gui.add_markdown(help_markdown(self.map, self.episode_action is not None,
                                                  self.integrator.settings))
            client.gui.add_button("Close").on_click(lambda _: modal.close())

    # ------------------------------------------------------------------ messages

    def receive(self, text: str, now: float) -> None:
        """One message of the device script, received at ``now`` [s] (monotonic)."""
        try:
            state = parse_device_state(text)
        except InputError as exc:
            self._log.line(logging.WARNING, "bad state", "client %s: %s",
                           getattr(self.view, "id", "?"), exc)
            return
        self.received += 1
        app = self.view.app
        pressed = new_presses(self.presses, state.presses)
        self.presses = state.presses
        if not app.seat.is_operator(getattr(self.view, "id", -1)):
            self.integrator.release()
            self.ignored += 1
            phone = state.phone is not None and state.phone.deadman
            used = state.keys or state.gamepad_id or state.space_id or pressed or phone
            if used and now - self._told >= TELL_EVERY:
                self._told = now
                self.view.notify("Your device is ignored", "Only the operator's devices "
                                 "(gamepad, SpaceMouse, keyboard, phone) drive the target; "
                                 "you are watching. Take control to drive.", color="yellow")
            return
        self.state = state
        if self.episode_action is not None:
            for action in pressed:
                self.episode_action(action)
        device, sample = device_sample(state, self.map, self.active,
                                       self.integrator.settings.dead_zone)
        self.active = device
        loop = app.loop
        status = loop.status()
        if status.recording:  # the raw axes, for /master/raw (mmteleop.io.master_raw)
            pad_id, axes, buttons = _raw_pad(state, device)
            self.view.requests.send("master raw", NoteMasterRaw(
                device or "none", pad_id, axes, buttons, tuple(sorted(state.keys))))
        if status.scenario_active:
            sample = type(sample)()  # a scenario drives: the dead-man is off
        if self._other_target_on_its_way() or (sample.deadman and self._own):
            return  # (its own request on its way: the next message integrates the time)
        cmd = status.command
        self._resync_if_moved(cmd)
        forward, up = camera_axes(self.client)
        step = self.integrator.step(
            sample, now, target=(cmd.p_world_target, cmd.q_world_target),
            ee_position=loop.latest.p_world_ee, eps_now=float(cmd.eps),
            forward=forward, screen_up=up)
        self._show_status(self.integrator.engaged)
        if step is not None:
            self._send(step, state.t_ms, status.eps_source == "manual")

    def _other_target_on_its_way(self) -> bool:
        """True (and the integration restarts, as a new press) while a target of another
        control of this page (the box, the gizmo, ...) is on its way to the loop: a device
        message integrated now would start from the target before it, land after it
        (the loop in a process of its own answers later) and put the old track back.
        The next message after it seeds from the loop's target: the newest."""
        requests = self.view.requests
        self._own = self._own and requests.busy(DEVICE_KEY)
        if not (requests.busy(DEVICE_KEY) and not self._own
                or any(requests.busy(k) for k in OTHER_TARGET_KEYS)):
            return False
        self.integrator.release()
        self._applied = None
        return True

    def _resync_if_moved(self, cmd: Any) -> None:
        """Another control (the gizmo, the box, a hold or reset) moved the target: the
        integrator carries on from there."""
        if self._applied is None or self.view.requests.busy(DEVICE_KEY):
            return
        p, q = self._applied
        if (np.max(np.abs(np.asarray(cmd.p_world_target) - p)) > 1e-9
                or np.max(np.abs(np.asarray(cmd.q_world_target) - q)) > 1e-9):
            self.integrator.resync(cmd.p_world_target, cmd.q_world_target)
            self._applied = None

    def _send(self, step: MasterStep, t_ms: float | None, manual: bool) -> None:
        requests = self.view.requests
        if step.moved:
            demos = getattr(self.view.app, "demos", None)
            if demos is not None and self.active:
                demos.note_device(self.active)  # the episode's input_device

            def answered(fut: Future[Any], latest: bool) -> None:
                self._answered(fut, latest, step, t_ms)

            self._own = True
            requests.send(DEVICE_KEY, SetTarget(step.p, step.q), answered=answered)
        if step.eps is not None and manual:
            requests.send("master eps", SetEps(step.eps),
                          answered=lambda fut, latest: self._eps_answered(fut, latest, t_ms))

    def _answered(self, fut: Future[Any], latest: bool, step: MasterStep,
                  t_ms: float | None) -> None:
        try:
            self._own = False
            p, q = fut.result()
        except Exception as exc:  # the loop refused (it is gone, ...): hold
            self.integrator.release()
            self._log.line(logging.WARNING, "refused", "device target refused: %s", exc)
            return
        self._latency(t_ms)
        p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
        if latest:
            self._applied = (p, q)
            same_q = np.allclose(q, step.q, atol=1e-9)
            if not (np.allclose(p, step.p, atol=1e-9) and same_q):
                # Clamped by the loop: no wind-up (an orientation the loop kept as sent
                # does not re-anchor a phone's attitude mapping).
                self.integrator.resync(p, None if same_q else q)

    def _eps_answered(self, fut: Future[Any], latest: bool, t_ms: float | None) -> None:
        try:
            eps = float(fut.result())
        except Exception:
            return
        self._latency(t_ms)
        if latest:
            self.integrator.resync(self.integrator.pose[0], None, eps)

    def _latency(self, t_ms: float | None) -> None:
        if t_ms is not None:
            self.latencies.append(time.time() * 1000.0 - t_ms)

    def _show_status(self, engaged: bool) -> None:
        text = status_line(self.active, self.state, engaged, self.map)
        if text != self._status:
            self._status = text
            self.status_md.content = text


def device_metadata(app: Any) -> dict[str, Any]:
    """A recording's ``master`` metadata: the devices in use when it starts (the
    operator's browser's, and a ``--master`` script's) and the mapping."""
    view = getattr(app, "views", {}).get(app.seat.operator)
    channel: DeviceChannel | None = getattr(view, "devices", None)
    state = None if channel is None else channel.state
    feed = getattr(app, "master_feed", None)
    return {"master": {
        "browser_device": None if channel is None else channel.active,
        "gamepad": None if state is None else state.gamepad_id,
        "spacemouse": None if state is None else state.space_id,
        "script": None if feed is None else feed.name,
        "mapping": app.input_map.describe()}}


def operator_camera(app: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The operator's browser's view direction and screen-up (or None, None)."""
    view = getattr(app, "views", {}).get(app.seat.operator)
    return (None, None) if view is None else camera_axes(view.client)


def start_master(app: Any, device: MasterInput) -> MasterFeed:
    """Drive ``app``'s loop with a Python ``device`` (``serve --master``), in the frame of
    the operator's camera (when nobody operates: the world's +y is forward)."""
    feed = MasterFeed(app.loop, device, app.input_map.settings,
                      view=lambda: operator_camera(app))
    app.master_feed = feed
    demos = getattr(app, "demos", None)
    if demos is not None:
        feed.on_move = lambda name: demos.note_device(f"script:{name}")
    logger.info("master device %s at %.0f Hz", feed.name, 1.0 / feed.period)
    return feed.start()
