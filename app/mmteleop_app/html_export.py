"""One self-contained HTML file that plays a recording offline: ``mmteleop export --html``.

The recording drives the page's own scene (:func:`~mmteleop_app.robot_scene.recorded_scene`,
as replay: every robot's :class:`~mmteleop_app.robot_scene.DescribedRobotScene` with its
URDF meshes; the
robot, the target, the error line and the activation tints following ε) in a private
viser server that no browser connects to; viser's scene serializer records every scene
message with the playback time it belongs to (``insert_sleep`` between frames), and
``as_html`` puts the compressed messages and viser's built client into one HTML page.
The page plays, pauses, scrubs and changes speed with viser's playback bar, from
``file://``, without any network request.

What the page has and the export does not: the GUI panels (viser serializes the scene
only) — so the time, ε and the sections' active shares are a label in the 3D scene,
and the trails are drawn in pieces that never change once sent (the live page resends
its whole trail every few frames, which in a file would cost megabytes a minute).
"""

from __future__ import annotations

import contextlib
import html
import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser

from mmteleop.io import Recording
from mmteleop.io.atomic import atomic_output
from mmteleop.io.clip import Clip, frame_camera, session_time
from mmteleop.io.metadata import RunMetadata
from mmteleop.io.recorded_robot import RecordedRobot, recorded_robot

from .robot_scene import recorded_scene
from .scene import ARM_RGB, PLATFORM_RGB
from .trails import BACKGROUND_RGB as _BACKGROUND_RGB

__all__ = ["HUD_HEIGHT", "MAX_FRAMES", "HtmlExport", "build_html", "export_camera",
           "export_html"]

MAX_FRAMES = 9000
"""Cap on the frames of one export (5 min at 30 fps): a longer clip is played at a
lower frame rate, ``MAX_FRAMES / duration``, so that the file stays a few MB."""
TRAIL_SECONDS = 20.0
"""Age at which a trail piece is removed [s] (the live page's trail window)."""
TRAIL_RATE = 20.0
"""Samples per second of the trails [1/s]."""
TRAIL_PIECE = 0.5
"""Length of one trail piece [s]: sent once, recoloured as it ages, then removed."""
_FADE_LEVELS = (0.0, 0.3, 0.55, 0.75)
"""Blend towards the background of a piece aged 0-5, 5-10, 10-15, 15-20 s."""

HUD_HEIGHT = 1.9
"""Height of the time/ε label over the platform [m] (above the shipped robots' heads)."""


def export_camera(states: Any) -> Any:
    """The export's camera: it sees the robot, the target and the label over the robot
    throughout ``states`` (issue 25: the label of a short page recording, whose camera
    framed the robot closely, was above the view)."""
    return frame_camera(states, top=HUD_HEIGHT + 0.35)


Progress = Callable[[int, int], object]
"""Called with (frames done, frames in all) while exporting."""


@dataclass(frozen=True)
class HtmlExport:
    """What :func:`export_html` wrote.

    Attributes:
        path: The HTML file.
        n_frames: Frames in the export.
        fps: Their rate [1/s] (lower than asked when :data:`MAX_FRAMES` capped it).
        duration: Length of the clip [s].
        n_bytes: Size of the file [bytes].
    """

    path: Path
    n_frames: int
    fps: float
    duration: float
    n_bytes: int


class _Trail:
    """A trail as pieces of line segments: each piece is sent once, when complete,
    recoloured when it enters an older fade level and removed after
    :data:`TRAIL_SECONDS`; the piece being drawn (the head) is resent when it grows.

    Args:
        scene: Where to draw.
        name: Scene-node prefix.
        t: Session times of the samples [s], (n,).
        points: Sample positions, world frame [m], (n, 3).
        rgb: Colour of a new piece.
        thickness: Line thickness [m].
    """

    def __init__(self, scene: viser.SceneApi, name: str, t: np.ndarray, points: np.ndarray,
                 rgb: tuple[int, int, int], thickness: float) -> None:
        self._scene, self._name, self._t, self._p = scene, name, t, points.astype(np.float32)
        self._rgb, self._thickness = np.asarray(rgb, float), thickness
        self._per_piece = max(1, round(TRAIL_PIECE * TRAIL_RATE))
        self._pieces: dict[int, tuple[viser.LineSegmentsHandle, float, int]] = {}
        self._sent = 0  # pieces sent
        self._head: viser.LineSegmentsHandle | None = None
        self._head_n = -1

    def _colour(self, level: int) -> np.ndarray:
        c = self._rgb * (1.0 - _FADE_LEVELS[level]) + _BACKGROUND_RGB * _FADE_LEVELS[level]
        return np.array(c, dtype=np.uint8)

    def _segments(self, lo: int, hi: int, tip: np.ndarray | None = None) -> np.ndarray:
        pts = self._p[lo:hi + 1]
        if tip is not None:
            pts = np.concatenate([pts, tip[None].astype(np.float32)])
        return np.stack([pts[:-1], pts[1:]], axis=1)

    def update(self, now: float, tip: np.ndarray) -> None:
        """Show the trail up to session time ``now``, ending at ``tip`` (3,) [m]."""
        n = int(np.searchsorted(self._t, now, side="right"))  # samples up to now
        m = self._per_piece
        while (self._sent + 1) * m < n:  # piece k spans samples [k m, (k + 1) m]
            k = self._sent
            handle = self._scene.add_line_segments(
                f"{self._name}/{k}", points=self._segments(k * m, (k + 1) * m),
                colors=self._colour(0), thickness=self._thickness)
            self._pieces[k] = (handle, float(self._t[(k + 1) * m]), 0)
            self._sent += 1
        for k, (handle, t_end, level) in list(self._pieces.items()):
            age = now - t_end
            if age >= TRAIL_SECONDS:
                handle.remove()
                del self._pieces[k]
                continue
            new = min(len(_FADE_LEVELS) - 1, int(age / (TRAIL_SECONDS / len(_FADE_LEVELS))))
            if new != level:
                handle.colors = self._colour(new)
                self._pieces[k] = (handle, t_end, new)
        lo = self._sent * m
        if n - lo >= 1 and n != self._head_n:
            self._head_n = n
            points = self._segments(lo, n - 1, tip)
            if self._head is None:
                self._head = self._scene.add_line_segments(
                    f"{self._name}/head", points=points, colors=self._colour(0),
                    thickness=self._thickness)
            else:
                self._head.points = points


def _samples(recording: Recording, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trail samples at :data:`TRAIL_RATE`: times [s], platform and end-effector points."""
    step = max(1, round((len(t) - 1) / max(t[-1], 1e-9) / TRAIL_RATE)) if len(t) > 1 else 1
    idx = np.arange(0, len(t), step)
    states = recording.states
    base = np.array([[states[i].base[0], states[i].base[1], 0.01] for i in idx])
    ee = np.array([states[i].p_world_ee for i in idx])
    return t[idx], base, ee


def _frames(server: viser.ViserServer, recording: Recording, clip: Clip, scene: Any,
            robot: RecordedRobot, progress: Progress | None) -> viser.infra.StateSerializer:
    """Record the clip's frames into a scene serializer of ``server``."""
    run_t = session_time(np.array([s.t for s in recording.states]))
    ts, base, ee = _samples(recording, run_t)
    hud = server.scene.add_label("/hud", "", position=(0.0, 0.0, HUD_HEIGHT),
                                 font_screen_scale=1.3, anchor="bottom-center")
    serializer = server.get_scene_serializer()
    trails = (_Trail(server.scene, "/export_trails/platform", ts, base, PLATFORM_RGB, 0.018),
              _Trail(server.scene, "/export_trails/ee", ts, ee, ARM_RGB, 0.012))
    shown_text, shown_at = "", np.full(2, np.inf)
    dt = 1.0 / clip.fps
    for k, (t, i) in enumerate(zip(clip.frame_times, clip.indices, strict=True)):
        state = recording.states[int(i)]
        scene.update(state, robot.activation(state.eps))
        trails[0].update(float(t), np.array([state.base[0], state.base[1], 0.01]))
        trails[1].update(float(t), np.asarray(state.p_world_ee))
        text = robot.hud_text(float(t), state)  # the recording's time
        if text != shown_text:
            hud.text = shown_text = text
        if np.max(np.abs(state.base[:2] - shown_at)) > 1e-3:
            shown_at = np.array(state.base[:2], float)
            hud.position = (float(shown_at[0]), float(shown_at[1]), HUD_HEIGHT)
        if k + 1 < clip.n_frames:
            serializer.insert_sleep(dt)
        if progress is not None:
            progress(k + 1, clip.n_frames)
    return serializer


def build_html(recording: Recording, clip: Clip, *, title: str = "mmteleop recording",
               urdf_path: Path | None = None, progress: Progress | None = None) -> str:
    """The HTML page playing ``clip`` of ``recording`` (a complete, offline document)."""
    run = RunMetadata.from_metadata(recording.metadata)
    robot = recorded_robot(recording.metadata, run.weights)  # before a server starts
    with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: nobody connects
        server = viser.ViserServer(host="127.0.0.1", port=0, label=title, verbose=False)
    try:
        first = [recording.states[int(i)] for i in clip.indices]
        view = export_camera(first)
        server.initial_camera.position = tuple(view.position)
        server.initial_camera.look_at = tuple(view.look_at)
        server.initial_camera.up = (0.0, 0.0, 1.0)
        server.initial_camera.fov = view.fov
        scene = recorded_scene(server, robot, list(run.joint_names),
                               trail_seconds=TRAIL_SECONDS, urdf_path=urdf_path)
        serializer = _frames(server, recording, clip, scene, robot, progress)
        page = serializer.as_html()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
    return page.replace("<title>Viser</title>", f"<title>{html.escape(title)}</title>", 1)


def export_html(recording: Recording, out: str | Path, *, fps: float = 30.0,
                start: float | None = None, end: float | None = None, title: str | None = None,
                max_frames: int = MAX_FRAMES, progress: Progress | None = None) -> HtmlExport:
    """Write the HTML page playing ``recording`` from ``start`` to ``end`` to ``out``.

    Args:
        recording: The recording (:func:`mmteleop.io.read_recording`).
        out: The HTML file to write (replaced only when the export succeeds).
        fps: Frames per second of playback (lowered to fit ``max_frames``).
        start: First session time [s] (0: the first recorded state).
        end: Last session time [s]; None: the end of the recording.
        title: The page's title; default: the recording's file name.
        max_frames: Cap on the number of frames.
        progress: Called with (frames done, frames in all).

    Raises:
        mmteleop.exceptions.UsageError: nothing to export, a bad clip, or ``out`` cannot
            be written (no partial file is left).
        mmteleop.exceptions.ParamsError: the recorded robot cannot be drawn here (its
            URDF is missing, e.g. without the robots extra).
    """
    clip = Clip.of(recording.states, fps, start, end, max_frames=max_frames)
    with atomic_output(out, "HTML") as tmp:
        page = build_html(recording, clip, title=title or Path(recording.path).name,
                          progress=progress)
        tmp.write_text(page, encoding="utf-8")
    path = Path(out)
    return HtmlExport(path=path, n_frames=clip.n_frames, fps=clip.fps, duration=clip.duration,
                      n_bytes=path.stat().st_size)
