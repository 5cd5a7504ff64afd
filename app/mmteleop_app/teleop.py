"""Live teleoperation in the browser: ``mmteleop serve``.

A thin layer wiring library objects to viser: the :class:`~mmteleop.runtime.ControlLoop`
runs the controller on its own thread; this module draws its latest state at a steady
display rate (:mod:`.scene`, :mod:`.plots`) and gives every browser its controls
(:mod:`.client_view`), which turn browser events into validated loop inputs. One browser
at a time is the operator (:class:`~mmteleop.runtime.OperatorSeat`); everyone else
watches with disabled inputs that the server ignores anyway.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import viser

from mmteleop.runtime import (
    HistorySnapshot,
    InputMap,
    LoopClient,
    LoopSpec,
    LoopStats,
    OperatorAccess,
    OperatorSeat,
    RateLimitedLog,
    ReachCheck,
    RecordingStatus,
    RemoteLoop,
    reach_check,
)
from mmteleop.runtime.commands import StartRecording
from mmteleop.runtime.demonstrations import CollectOptions

if TYPE_CHECKING:  # the page's process imports no loop (issue 23): --loop-thread builds one
    from mmteleop.runtime import ControlLoop

from ._viser_private import remote_address
from .client_view import ClientView
from .downloads import Downloads
from .flow import DisplayFlow, add_display_clock, clock_html
from .page import start_server, stop_display
from .page_asks import PageAsks
from .page_robot import add_heading, build_ghosts, build_page_robot
from .share import sweep_stale_shares
from .signals import Stoppable
from .tuning import FLUSH_SECONDS, PIECE_SECONDS, freeze_heap, shorten_switch_interval, warm_icons

logger = logging.getLogger(__name__)


def default_loop(rate: float, realtime: bool = True, robot: str | None = None) -> ControlLoop:
    """The served loop in this process (:class:`~mmteleop.runtime.LoopSpec`: velocity
    limits on, plots and trails sampled at 20 Hz, real-time where permitted)."""
    return LoopSpec(rate=rate, realtime=realtime, robot=robot).build()


def served_loop(rate: float, realtime: bool, robot: str | None,
                process: bool, keep_cpus_awake: bool = False) -> LoopClient:
    """The served loop: with ``process``, started in a process of its own with its
    recorder (issue 17: no viewer can delay it); else in this one."""
    spec = LoopSpec(rate=rate, realtime=realtime, robot=robot,
                    keep_cpus_awake=keep_cpus_awake)
    if not process:
        return spec.build()
    loop = RemoteLoop(spec)
    loop.start()
    return loop


def record_and_serve(loop: LoopClient, record: Path | None, host: str, port: int,
                     server: viser.ViserServer | None = None,
                     metadata: dict[str, Any] | None = None) -> viser.ViserServer:
    """Start recording to ``record`` (if given; ``metadata`` added to the file's), then
    the server (or use ``server``, serving already:
    :func:`~mmteleop_app.serving.serve`). A file that cannot be written is an error at
    start, not a server left running (the caller stops a ``server`` it gave); on any
    failure the loop stops (a loop process ends)."""
    try:
        if record is not None:
            path = loop.call(StartRecording(Path(record), metadata))
            logger.info("recording to %s", path)
            # An existing file is never overwritten: say where the session really goes.
            print(f"mmteleop: recording to {path}", flush=True)
        warm_icons()
        return server if server is not None else start_server(host, port, "mmteleop")
    except BaseException:
        loop.stop()
        raise


def tell_if_loop_gone(app: TeleopApp) -> bool:
    """If the loop's process has ended (:attr:`RemoteLoop.gone
    <mmteleop.runtime.RemoteLoop.gone>`), free the seat (nobody operates a loop that is
    gone) and tell every browser why. Returns True if it did."""
    gone = getattr(app.loop, "gone", None)
    if gone is None:
        return False
    operator = app.seat.operator
    if operator is not None:
        app.seat.release(operator)
        app.refresh_roles()
    status = app.loop.status().recording_status  # the last one it published
    if status is not None and status.active:  # what it wrote is recoverable: offer it
        app.remember_recording(status)
    app.notify_all("Control loop stopped", gone)
    return True


MAX_GONE = 10_000
"""Most ids of clients that left before their connect handler ran, kept so that the
handler drops them (ids only grow; the oldest are forgotten first)."""


class TeleopApp(Stoppable):
    """The live teleoperation server: control loop + viser scene + per-client controls.

    Args:
        host, port: Interface and TCP port to listen on.
        rate: Control rate [Hz].
        record: Start recording to this file at once (its folder also receives the
            recordings started from the page); None: recordings go to ``./runs``.
        display_rate, plot_rate, trail_rate: Rates [Hz] of the scene, the plots (each
            sends every chart's whole window) and the trails (their newest chunk).
        client_rate: Rate [Hz] of each browser's own controls' updates (in turns).
        loop: Use this loop instead of building one (tests).
        token: Operator token needed to take control (None: anybody may, and the first
            client to connect becomes the operator). See :mod:`mmteleop.runtime.access`.
        access: Use this access check instead of building one from ``token`` (tests).
        realtime: Real-time mode of the loop where permitted (not with ``loop``).
        keep_cpus_awake: With ``realtime``, CPUs kept awake (``serve --realtime``).
        flow_control: Hold back a browser's updates while it does not keep up
            (:class:`~mmteleop_app.flow.DisplayFlow`); False: only measured (bench).
        display_clock: Put ``time.monotonic()`` in the page with every frame (hidden
            ``#mmteleop-display-clock``, ``data-t``): how old a view is (tests, bench).
        loop_process: The loop and its recorder in a process of their own (not with
            ``loop``): :func:`served_loop`.
        server: Serve on this server (serving already, its starting page shown:
            :func:`~mmteleop_app.serving.serve`); None: start one.
        collect: Collect demonstrations (the Demonstrations folder:
            :class:`~mmteleop.runtime.demonstrations.DemoSession`); None: no folder.
        input_map: The devices' mapping (``serve --input-map``; :mod:`.devices`).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        rate: float = 200.0,
        record: Path | None = None,
        *,
        display_rate: float = 30.0,
        plot_rate: float = 4.0,
        trail_rate: float = 5.0,
        client_rate: float = 10.0,
        loop: LoopClient | None = None,
        token: str | None = None,
        access: OperatorAccess | None = None,
        realtime: bool = True,
        keep_cpus_awake: bool = False,
        robot: str | None = None,
        flow_control: bool = True,
        display_clock: bool = False,
        loop_process: bool = False,
        server: viser.ViserServer | None = None,
        collect: CollectOptions | None = None,
        input_map: InputMap | None = None,
    ) -> None:
        # A short switch interval bounds the control thread's wait for the GIL (tuning).
        self._switch_interval = shorten_switch_interval()
        self.loop = loop or served_loop(rate, realtime, robot, loop_process, keep_cpus_awake)
        self._gone_told = False
        self.access = access or OperatorAccess(token)
        self.seat = OperatorSeat(auto_assign=not self.access.required)
        self.reach: ReachCheck | None = None
        self.recordings_dir = Path(record).parent if record is not None else Path("runs")
        self.recordings_dir_explicit = record is not None
        self.last_recording: Path | None = None
        self.last_identity: tuple[int, int] | None = None
        self.demos = None if collect is None else collect.session(self.loop.robot.name)
        self.downloads = Downloads()
        sweep_stale_shares()  # folders of killed pages' exports (issue 26, H3)
        # Refused token tries: one line per kind per 10 s, with a count (issue 11, W13).
        self.refusals = RateLimitedLog(logging.getLogger("mmteleop_app.controls.operator"))
        self.input_map = input_map or InputMap()
        self.display_rate, self.plot_rate = float(display_rate), float(plot_rate)
        self.trail_rate, self.client_rate = float(trail_rate), float(client_rate)
        self.views: dict[int, ClientView] = {}
        self._gone: set[int] = set()  # left before their controls were built
        self._views_lock = threading.Lock()
        # Browsers connecting together build their controls one after the other (viser
        # calls _on_connect from its thread pool): fewer threads fighting for the GIL.
        self._build_lock = threading.Lock()
        self.asks = PageAsks(self.loop, self._recording_failed)
        self._stop = threading.Event()
        self.closed = False
        self._display_thread: threading.Thread | None = None
        self.frames = 0
        """Display frames run so far (the bench relates bytes sent to them)."""

        self.server = record_and_serve(self.loop, record, host, port, server,
                                       {"master": {"mapping": self.input_map.describe()}})
        self.flow = DisplayFlow(self.server, enabled=flow_control)
        drawn = build_page_robot(self.server, self.loop.robot)
        add_heading(self.server, drawn.section_names)
        self.scene, self.plots = drawn.scene, drawn.plots
        self._sections, self.section_names = drawn.sections, drawn.section_names
        self.section_gui_colors, self.eps_marks = drawn.section_gui_colors, drawn.eps_marks
        self.clock = add_display_clock(self.server) if display_clock else None
        self.ghost_scene = build_ghosts(self.server, self.loop, self.plots)
        # The display thread yields the GIL to the control thread around its steps.
        self.scene.pace = self.plots.pace = self._pace
        if self.ghost_scene is not None:
            self.ghost_scene.pace = self._pace

        self.server.on_client_connect(self.asks.learn_event_loop)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        freeze_heap()
        self.loop.start()

    @property
    def port(self) -> int:
        """The TCP port actually served."""
        return self.server.get_port()

    def _pace(self, need: float = PIECE_SECONDS) -> None:
        self.loop.yield_to_step(need)

    def loop_stats(self) -> LoopStats:
        """The loop's statistics for the status panels, never waited for
        (:meth:`PageAsks.stats <mmteleop_app.page_asks.PageAsks.stats>`)."""
        return self.asks.stats()

    def on_loop(self, fn: Callable[[], None]) -> None:
        """See :meth:`PageAsks.on_loop <mmteleop_app.page_asks.PageAsks.on_loop>`."""
        self.asks.on_loop(fn)

    def remember_recording(self, status: RecordingStatus) -> None:
        """The recording *Download last recording* sends from now on (and its file's
        identity, so a file swapped for another afterwards is refused)."""
        self.last_recording, self.last_identity = status.path, status.identity

    def viewer_count(self) -> int:
        """Browsers connected now (whose controls are built)."""
        return len(self.views)

    # ------------------------------------------------------------ clients

    def _on_connect(self, client: viser.ClientHandle) -> None:
        # viser runs the connect and disconnect handlers on its thread pool, unordered: a
        # client that left while (or before) its controls were built is dropped here.
        cid = client.client_id
        if self._left(cid):
            return
        self.access.connect(cid, remote_address(self.server, cid))
        operator = self.seat.connect(cid)
        logger.info("client %d connected%s", cid, " (operator)" if operator else "")
        with self._build_lock:
            view = ClientView(self, client)
        with self._views_lock:
            gone = cid in self._gone
            self._gone.discard(cid)
            if not gone:
                self.views[cid] = view
        if gone:
            self.access.forget(cid)
            if self.seat.disconnect(cid):
                self.asks.release_operator()
        self.refresh_roles()

    def _left(self, cid: int) -> bool:
        """True (and forgotten) if client ``cid`` disconnected before its connect ran."""
        with self._views_lock:
            if cid in self._gone:
                self._gone.discard(cid)
                return True
            return False

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._views_lock:
            if self.views.pop(client.client_id, None) is None:
                # its connect handler has not finished (or not started): it must not add it
                self._gone.add(client.client_id)
                while len(self._gone) > MAX_GONE:
                    self._gone.discard(min(self._gone))
        self.access.forget(client.client_id)
        self.flow.forget(client.client_id)
        if self.seat.disconnect(client.client_id):
            # Dead-man: hold the current pose, velocities zero from the next step.
            self.asks.release_operator()
            logger.info("operator %d left: holding, control is free", client.client_id)
        self.refresh_roles()

    def notify_all(self, title: str, body: str, color: Any = "red") -> None:
        """Pop a notification in every connected browser."""
        with self._views_lock:
            views = list(self.views.values())
        for v in views:
            v.notify(title, body, color=color)

    def refresh_roles(self) -> None:
        """Re-evaluate every client's enabled inputs."""
        with self._views_lock:
            views = list(self.views.values())
        status = self.loop.status()
        for v in views:
            try:
                v.refresh_role(status)
            except Exception:  # a client racing its disconnect
                logger.debug("refresh of client %d failed", v.id, exc_info=True)

    # ------------------------------------------------------------ display loop

    def _frame(self, k: int) -> None:
        """One display frame. The work is spread over frames (plots and trails on different
        frames, each browser's controls on every ``display/client_rate``-th frame, browsers
        staggered) so that no frame holds the GIL for long; every part is sent as one
        atomic batch (one wake-up of viser's event loop, not one per value)."""
        loop = self.loop
        state = loop.latest
        now = loop.status()  # one read of the loop's status for every browser this frame
        activation = tuple(self._sections.sections(state.eps))
        every = max(1, round(self.display_rate / self.plot_rate))
        plots_due = k % every == 0
        trail_every = max(1, round(self.display_rate / self.trail_rate))
        trails_due = k % trail_every == 1 % trail_every
        status_every = max(1, round(self.display_rate / 2.0))
        status_due = k % status_every == 0
        snap = loop.history.snapshot() if plots_due or trails_due or status_due else None
        if status_due:
            self._check_status(snap)
        with self._views_lock:
            views = list(self.views.values())
        sync_every = max(1, round(self.display_rate / self.client_rate))
        status_n = max(1, round(self.client_rate / 2.0))  # the status text at ~2 Hz
        due = [(v, ((k + i) // sync_every) % status_n == 0)
               for i, v in enumerate(views) if (k + i) % sync_every == 0]
        # Everything (shared scene and plots, each browser's controls, its values set on
        # the event loop in one call) is released together, right after a step: one burst.
        with contextlib.ExitStack() as batch:
            batch.enter_context(self.server.atomic())
            batch.enter_context(self.asks.batched())
            self.scene.update(state, activation,
                              (now.command.p_world_target, now.command.q_world_target))
            if self.ghost_scene is not None:
                self.ghost_scene.update([(g.name, g.latest) for g in loop.ghosts.ghosts])
            if snap is not None and trails_due:
                self.scene.update_trails(snap)
            if snap is not None and plots_due:
                self.plots.update(snap)
            if self.clock is not None:
                self.clock.content = clock_html(time.monotonic())
            for v, status_due in due:
                if self.flow.lagging(v.id):
                    continue  # it has not shown what it got: nothing new until it has
                self._pace()
                try:
                    batch.enter_context(v.client.atomic())
                    v.sync(activation, status_due, now)
                    self.flow.request(v.client)
                except Exception:
                    logger.debug("sync of client %d failed", v.id, exc_info=True)
            self._pace(FLUSH_SECONDS)

    def _check_status(self, snap: HistorySnapshot | None) -> None:
        """Say if a recording failed or the loop's process ended; re-evaluate whether the
        target is out of reach."""
        if not self._gone_told:
            self._gone_told = tell_if_loop_gone(self)
        self.asks.reap_failed_recording()  # never waited for (issue 23)
        if snap is not None:
            self.reach = reach_check(snap)

    def _recording_failed(self, failed: RecordingStatus) -> None:
        self.remember_recording(failed)
        self.notify_all("Recording stopped", failed.error or "unknown error")

    def run_forever(self) -> None:
        """Update the page at the display rate until :meth:`close` (or Ctrl-C)."""
        self._display_thread = threading.current_thread()
        period = 1.0 / self.display_rate
        k = 0
        next_t = time.perf_counter()
        while not self._stop.is_set():
            try:
                self._frame(k)
            except Exception:
                logger.exception("display update failed")
            k += 1
            self.frames = k
            next_t += period
            delay = next_t - time.perf_counter()
            if delay < -period:
                next_t = time.perf_counter()
                delay = 0.0
            self._stop.wait(max(0.0, delay))

    def close(self) -> None:
        """Stop the loop (finalising any recording) and the server; idempotent."""
        if self.closed:
            return
        self.closed = True
        stop_display(self._stop, self._display_thread)
        status = self.loop.stop()
        if status is not None:
            logger.info(
                "recording finalised: %s (%d states)", status.path, status.n_written
            )
            self.remember_recording(status)
        self.downloads.close()
        self.server.stop()
        sys.setswitchinterval(self._switch_interval)

