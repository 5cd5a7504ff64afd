"""Replay a recorded session in the browser: ``mmteleop replay FILE``.

No controller runs: the recorded states drive the same scene and plots as the live
page (robot, target, fading trails, activation tint), under a timeline with play,
pause, speed and scrubbing shared by all viewers.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import viser

from mmteleop.io import Recording, read_recording
from mmteleop.io.clip import session_time
from mmteleop.io.metadata import RunMetadata
from mmteleop.io.recorded_robot import recorded_robot
from mmteleop.runtime import HistorySnapshot
from mmteleop.state import StepState

from .camera import BODY, FollowCamera, add_follow_toggle, framing_points
from .ghost_plots import ghost_overlay
from .ghost_scene import GhostScene
from .page import HOME_CAMERA, home_direction, start_server, stop_display
from .plots import add_plot_panel
from .replay_ghosts import ReplayGhost, load_ghosts
from .robot_scene import recorded_scene
from .signals import Stoppable, serve_until_stopped

logger = logging.getLogger(__name__)

__all__ = ["ReplayApp", "replay", "session_time"]

SPEEDS = ("0.25×", "0.5×", "1×", "2×", "4×")
"""Playback speeds offered in the page."""
WINDOW = 20.0
"""Width of the plot window and age of the fully faded trail [s]."""


def _slice(snap: HistorySnapshot, sl: slice) -> HistorySnapshot:
    return snap.sliced(sl)


class ReplayApp(Stoppable):
    """Serves one recording with a timeline.

    Args:
        recording: The recording (from :func:`mmteleop.io.recording.read_recording`).
        host: Interface to listen on.
        port: TCP port.
        display_rate: Scene update rate [Hz].
        urdf_path: URDF to draw; defaults to the embedded robot.
        label: Shown in the page (e.g. the file name).
        ghosts: Other recordings to draw as ghost robots on the same timeline (e.g.
            the other controllers of a ``mmteleop compare`` run).
    """

    def __init__(
        self,
        recording: Recording,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        display_rate: float = 30.0,
        urdf_path: Path | None = None,
        label: str = "recording",
        ghosts: Sequence[ReplayGhost] = (),
    ) -> None:
        states: list[StepState] = list(recording.states)
        if not states:
            raise ValueError(f"{label}: the recording holds no states")
        self.states = states
        self.metadata = dict(recording.metadata)
        run = RunMetadata.from_metadata(self.metadata)
        for warning in run.warnings:
            logger.warning("%s: %s", label, warning)
        dt, self._weights, joint_names = run.dt, run.weights, list(run.joint_names)
        self.t = session_time(np.array([s.t for s in states]), dt)
        self.duration = float(self.t[-1])
        rate = (len(states) - 1) / self.duration if self.duration > 0 else 1.0
        self._dec = max(1, round(rate / 20.0))
        full = HistorySnapshot.from_states(states[:: self._dec])
        self._snap = full.replaced(t=self.t[:: self._dec])
        self.display_rate = float(display_rate)
        self.playing = False
        self.speed = 1.0
        self.time = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        self._display_thread: threading.Thread | None = None

        self.server = start_server(host, port, "mmteleop replay")
        self._add_scene(urdf_path, joint_names, len(states[0].dq), label)
        self.ghosts = list(ghosts)
        self.ghost_scene: GhostScene | None = None
        if self.ghosts:
            from mmteleop.robot.recorded import description_from_metadata
            from mmteleop.robot.shipped import embedded_description

            self.ghost_scene = GhostScene(self.server, description_from_metadata(self.metadata)
                                          or embedded_description(urdf_path))
            self.plots.overlay = ghost_overlay(
                lambda: [(g.name, g.window(self.time - WINDOW, self.time)) for g in self.ghosts])

        gui = self.server.gui
        note = " · **truncated file**" if recording.truncated else ""
        gui.add_markdown(
            f"**mmteleop replay** — `{label}`: {len(states)} states, "
            f"{self.duration:.1f} s{note}. No controller runs.",
            order=0,
        )
        if self.ghosts:
            names = ", ".join(f"`{g.name}`" for g in self.ghosts)
            gui.add_markdown(f"Ghosts (dashed in the plots): {names}.", order=0.4)
        for w in list(getattr(recording, "warnings", []) or [])[:3]:
            gui.add_markdown(f"*{w}*", order=0.5)
        with gui.add_folder("Timeline", order=1):
            self.slider = gui.add_slider(
                "Time [s]", min=0.0, max=max(self.duration, 1e-3),
                step=max(1e-3, round(self.duration / 2000.0, 3)), initial_value=0.0,
            )
            self.play_btn = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.speed_dd = gui.add_dropdown("Speed", SPEEDS, initial_value="1×")
            self.loop_cb = gui.add_checkbox("Loop", initial_value=False)
            self.info_md = gui.add_markdown("")
            # The slider's number box is 3 rem wide: too narrow for "17.873".
            gui.add_html("<style>.mantine-Slider-root + .mantine-NumberInput-root"
                         "{width:4.5rem !important}</style>")
        self._follows: dict[int, FollowCamera] = {}
        self._follows_lock = threading.Lock()
        self._wire()
        self.seek(0.0)

    def _add_scene(self, urdf_path: Path | None, joint_names: list[str], n_joints: int,
                   label: str) -> None:
        """The recorded robot: the embedded one, or the described robot its metadata
        carries (docs/robots.md), with one activation per section."""
        self.robot = recorded_robot(self.metadata, self._weights)
        self._sections = self.robot.weighting
        self.scene: Any = recorded_scene(self.server, self.robot, joint_names,
                                         trail_seconds=WINDOW, urdf_path=urdf_path)
        self.plots = add_plot_panel(self.server, "Plots", window=WINDOW,
                                    n_joints=n_joints)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        follow = add_follow_toggle(client, order=0.5, home=home_direction(),
                                   initial=HOME_CAMERA)
        with self._follows_lock:
            self._follows[client.client_id] = follow

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._follows_lock:
            self._follows.pop(client.client_id, None)

    def _follow(self, state: StepState) -> None:
        """Each browser's camera keeps the robot and the target in view (:mod:`.camera`)."""
        points = framing_points(state.base, state.p_world_ee, state.p_world_target,
                                getattr(self.scene, "body", BODY))
        with self._follows_lock:
            follows = list(self._follows.values())
        for follow in follows:
            try:
                follow.update(*points)
            except Exception:  # a client racing its disconnect
                logger.debug("camera follow failed", exc_info=True)

    def _wire(self) -> None:
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

        @self.slider.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is None:  # our own update while playing
                return
            self.seek(self.slider.value)

        @self.play_btn.on_click
        def _(event: viser.GuiEvent) -> None:
            self.set_playing(not self.playing)

        @self.speed_dd.on_update
        def _(event: viser.GuiEvent) -> None:
            value = self.speed_dd.value
            if value in SPEEDS:
                self.speed = float(value.rstrip("×"))
            else:  # not one of ours: keep the previous speed
                self.speed_dd.value = f"{self.speed:g}×"

    # ------------------------------------------------------------ timeline

    def set_playing(self, playing: bool) -> None:
        """Start or pause playback (restarting from 0 at the end)."""
        with self._lock:
            if playing and self.time >= self.duration:
                self.time = 0.0
            self.playing = bool(playing)
        self.play_btn.label = "Pause" if self.playing else "Play"
        self.play_btn.icon = viser.Icon.PLAYER_PAUSE if self.playing else viser.Icon.PLAYER_PLAY

    def seek(self, t: Any) -> float:
        """Jump to session time ``t`` [s] (clamped; NaN keeps the current time)."""
        try:
            value = float(t)
        except (TypeError, ValueError):
            value = float("nan")
        with self._lock:
            if np.isfinite(value):
                self.time = min(self.duration, max(0.0, value))
            return self.time

    def index_at(self, t: float) -> int:
        """Index of the state shown at session time ``t``."""
        i = np.searchsorted(self.t, t + 1e-9, side="right") - 1
        return int(min(len(self.t) - 1, max(0, i)))

    def state_at(self, t: float) -> StepState:
        """The recorded state shown at session time ``t``."""
        return self.states[self.index_at(t)]

    def _window(self, t: float) -> HistorySnapshot:
        ts = self._snap.t
        hi = int(np.searchsorted(ts, t, side="right"))
        lo = int(np.searchsorted(ts, t - WINDOW, side="left"))
        return _slice(self._snap, slice(lo, max(hi, lo + 1)))

    def _frame(self, k: int, wall_dt: float) -> None:
        with self._lock:
            if self.playing:
                self.time += wall_dt * self.speed
                if self.time >= self.duration:
                    if self.loop_cb.value:
                        self.time = 0.0
                    else:
                        self.time = self.duration
                        self.playing = False
            t, playing = self.time, self.playing
        if not playing and self.play_btn.label != "Play":
            self.set_playing(False)
        state = self.state_at(t)
        activation = self.robot.activation(state.eps)
        plots_due = k % 3 == 0
        snap = self._window(t) if plots_due else None
        with self.server.atomic():
            self.scene.update(state, activation)
            if self.ghost_scene is not None:
                self.ghost_scene.update([(g.name, g.state_at(t)) for g in self.ghosts])
            if snap is not None:
                self.scene.update_trails(snap)
        if snap is not None:
            self.plots.update(snap)
            self._follow(state)
        if abs(self.slider.value - t) > 1e-9:
            self.slider.value = round(t, 3)
        self.info_md.content = (
            f"t = {t:.2f} / {self.duration:.2f} s · ε = {state.eps:.2f} · "
            f"|e_p| = {np.linalg.norm(state.e_p) * 1000:.1f} mm"
        )

    def run_forever(self) -> None:
        """Update the page until :meth:`close` (or Ctrl-C)."""
        self._display_thread = threading.current_thread()
        period = 1.0 / self.display_rate
        k = 0
        last = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            try:
                self._frame(k, now - last)
            except Exception:
                logger.exception("replay update failed")
            last = now
            k += 1
            self._stop.wait(max(0.0, period - (time.perf_counter() - now)))

    def close(self) -> None:
        """Stop serving; idempotent."""
        if self._closed:
            return
        self._closed = True
        stop_display(self._stop, self._display_thread)
        self.server.stop()

    @property
    def port(self) -> int:
        """The TCP port actually served."""
        return self.server.get_port()


def replay(path: Path, host: str = "127.0.0.1", port: int = 8080,
           ghosts: Sequence[Path] = ()) -> None:
    """Serve ``path`` (an MCAP recording) with a timeline; blocks until Ctrl-C.

    ``ghosts``: other recordings drawn as ghost robots (at most two), e.g. the other
    controllers of a ``mmteleop compare`` run.

    Raises:
        mmteleop.io.recording.RecordingError: a file cannot be read.
        ValueError: a recording holds no states, or too many ghosts.
        mmteleop.exceptions.ParamsError: the recorded robot cannot be drawn here (its
            URDF is missing, e.g. without the robots extra).
    """
    path = Path(path)
    rec = read_recording(path)
    loaded = load_ghosts([(Path(g).stem, read_recording(Path(g))) for g in ghosts])
    serve_until_stopped(
        lambda: ReplayApp(rec, host=host, port=port, label=path.name, ghosts=loaded),
        lambda app: [f"open http://{host}:{app.port}  (Ctrl-C or SIGTERM to stop)"],
        "mmteleop replay",
    )
