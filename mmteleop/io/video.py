"""An MP4 video of a recording: ``mmteleop export REC.mcap --video demo.mp4``.

Each frame is drawn on the CPU by :mod:`mmteleop.io.raster` (the robot's URDF
primitives, z-buffered, at twice the size and averaged down for smooth edges) with the
page's scene: ground grid, the platform and end-effector trails, the target, the error
line, the activation ring and joint markers tinted by ε; the time, ε and the sections'
active shares are printed over it. Frames go to H.264 through ``imageio-ffmpeg``
(which ships its own ffmpeg), the optional extra ``[video]``.
"""

from __future__ import annotations

import math
import os
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.exceptions import UsageError
from mmteleop.io.atomic import atomic_output
from mmteleop.io.clip import Clip, frame_camera, session_time
from mmteleop.io.metadata import RunMetadata
from mmteleop.io.raster import Camera, rasterize
from mmteleop.io.recorded_robot import RecordedRobot, recorded_robot
from mmteleop.io.recording import Recording
from mmteleop.io.video_robot import DescribedRobotMesh
from mmteleop.io.video_scene import ARM_RGB, PLATFORM_RGB, RobotMesh
from mmteleop.weighting import shares_percent

__all__ = ["VIDEO_SIZE", "VideoExport", "export_video", "render_frames"]

VIDEO_SIZE = (960, 540)
"""Default frame size (width, height) [px]."""
SUPERSAMPLE = 2
"""Frames are drawn at this multiple of their size and averaged down (anti-aliasing)."""
TRAIL_SECONDS = 20.0
"""Age at which a trail has faded out [s]."""
_TRAIL_RATE = 20.0
_BACKGROUND = np.array([240.0, 240.0, 240.0])
_EXTRA_HINT = 'the video export needs imageio-ffmpeg: pip install -e ".[video]"'

Progress = Callable[[int, int], object]
"""Called with (frames done, frames in all) while rendering."""


@dataclass(frozen=True)
class VideoExport:
    """What :func:`export_video` wrote.

    Attributes:
        path: The MP4 file.
        n_frames: Frames in it.
        fps: Their rate [1/s].
        duration: Length of the clip [s].
        width: Frame width [px].
        height: Frame height [px].
        n_bytes: Size of the file [bytes].
    """

    path: Path
    n_frames: int
    fps: float
    duration: float
    width: int
    height: int
    n_bytes: int


def _ffmpeg() -> Any:
    """The ``imageio_ffmpeg`` module, or a one-line error naming the extra."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise UsageError(_EXTRA_HINT) from None
    return imageio_ffmpeg


def _font(size: int) -> Any:
    """DejaVu Sans (matplotlib's own font, which has ε) at ``size`` px."""
    import matplotlib
    from PIL import ImageFont

    path = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    try:
        return ImageFont.truetype(str(path), size)
    except OSError:  # pragma: no cover - matplotlib always ships it
        return ImageFont.load_default()


def _segment_in_front(cam: Camera, a: np.ndarray, b: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray] | None:
    """The part of segment ``a``-``b`` (world [m]) in front of the camera, or None."""
    fwd = cam.axes()[2]
    da, db = float((a - cam.position) @ fwd), float((b - cam.position) @ fwd)
    near = 0.1
    if da < near and db < near:
        return None
    if da < near:
        a = a + (b - a) * (near - da) / (db - da)
    elif db < near:
        b = b + (a - b) * (near - db) / (da - db)
    return a, b


def _background(cam: Camera, centre: np.ndarray) -> Any:
    """The light grey ground with its grid (0.25 m cells, 1 m sections): a PIL image."""
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (cam.width, cam.height), tuple(int(c) for c in _BACKGROUND))
    draw = ImageDraw.Draw(img)
    half = 10.0
    cx, cy = round(float(centre[0])), round(float(centre[1]))
    for k in range(int(2 * half / 0.25) + 1):
        v = -half + 0.25 * k
        section = abs(v - round(v)) < 1e-9
        colour = (150, 150, 155) if section else (205, 205, 208)
        width = SUPERSAMPLE * (2 if section else 1)
        for a, b in ((np.array([cx + v, cy - half, 0.0]), np.array([cx + v, cy + half, 0.0])),
                     (np.array([cx - half, cy + v, 0.0]), np.array([cx + half, cy + v, 0.0]))):
            seg = _segment_in_front(cam, a, b)
            if seg is not None:
                xy, _ = cam.project(np.stack(seg))
                draw.line([tuple(xy[0]), tuple(xy[1])], fill=colour, width=width)
    return img


def _blend_discs(pixels: np.ndarray, cam: Camera, centres: np.ndarray, radius: float,
                 rgb: tuple[int, int, int], alpha: float) -> None:
    """Blend discs of ``rgb`` (the projected spheres of ``radius`` [m] at ``centres``
    (n, 3)) over ``pixels`` with opacity ``alpha``: the page's joint markers."""
    xy, depth = cam.project(centres)
    h, w = pixels.shape[:2]
    colour = np.asarray(rgb, np.float32)
    for (x, y), d in zip(xy, depth, strict=True):
        if d <= 0.1:
            continue
        r = radius * cam.height / (2 * math.tan(cam.fov / 2) * d)
        x0, x1 = max(0, int(x - r)), min(w, int(x + r) + 1)
        y0, y1 = max(0, int(y - r)), min(h, int(y + r) + 1)
        if x0 >= x1 or y0 >= y1:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        inside = (xx + 0.5 - x) ** 2 + (yy + 0.5 - y) ** 2 <= r * r
        patch = pixels[y0:y1, x0:x1]
        patch[inside] = (patch[inside] * (1 - alpha) + colour * alpha).astype(np.uint8)


class _Trails:
    """Platform and end-effector paths sampled at 20 Hz, drawn fading with age."""

    def __init__(self, recording: Recording, t: np.ndarray) -> None:
        step = max(1, round((len(t) - 1) / max(float(t[-1]), 1e-9) / _TRAIL_RATE))
        idx = np.arange(0, len(t), step)
        states = recording.states
        self.t = t[idx]
        self.base = np.array([[states[i].base[0], states[i].base[1], 0.01] for i in idx])
        self.ee = np.array([states[i].p_world_ee for i in idx])

    def draw(self, draw: Any, cam: Camera, now: float) -> None:
        hi = int(np.searchsorted(self.t, now, side="right"))
        lo = int(np.searchsorted(self.t, now - TRAIL_SECONDS, side="left"))
        if hi - lo < 2:
            return
        age = np.clip((now - self.t[lo:hi]) / TRAIL_SECONDS, 0.0, 1.0) * 0.9
        # One polyline per tenth of the fade: a few calls a frame, not one per segment.
        bucket = np.minimum((age / 0.09).astype(int), 9)
        for points, rgb, width in ((self.base, PLATFORM_RGB, 5), (self.ee, ARM_RGB, 3)):
            xy, depth = cam.project(points[lo:hi])
            if np.any(depth <= 0.1):
                continue
            for b in np.unique(bucket):
                sel = np.flatnonzero(bucket == b)
                run = np.arange(sel[0], min(sel[-1] + 2, len(xy)))  # joined to the next
                a = 0.09 * b + 0.045
                colour = np.asarray(rgb, float) * (1 - a) + _BACKGROUND * a
                draw.line([tuple(p) for p in xy[run]], fill=tuple(int(c) for c in colour),
                          width=width * SUPERSAMPLE // 2 + 1, joint="curve")


def _draw_target(draw: Any, cam: Camera, p: np.ndarray, q_wxyz: np.ndarray,
                 p_ee: np.ndarray) -> None:
    """The target frame's axes (x red, y green, z blue; 0.16 m), its red origin, and the
    error line from the end-effector to it."""
    w, x, y, z = (float(v) for v in q_wxyz)
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    s = SUPERSAMPLE
    xy, depth = cam.project(np.stack([p, p_ee, *(p + 0.16 * R[:, k] for k in range(3))]))
    if np.any(depth <= 0.1):
        return
    draw.line([tuple(xy[1]), tuple(xy[0])], fill=(220, 40, 40), width=2 * s)
    for k, colour in enumerate(((220, 40, 40), (40, 170, 40), (40, 80, 220))):
        draw.line([tuple(xy[0]), tuple(xy[2 + k])], fill=colour, width=3 * s)
    r = 0.022 * cam.height / (2 * math.tan(cam.fov / 2) * depth[0])
    draw.ellipse([xy[0, 0] - r, xy[0, 1] - r, xy[0, 0] + r, xy[0, 1] + r], fill=(220, 40, 40))


_Row = tuple[str, float, tuple[int, int, int]]
"""One bar of the HUD: the section's name, its value in [0, 1] and its colour."""


def _draw_hud(img: Any, line: str, rows: Sequence[_Row], fonts: tuple[Any, Any],
              note: str | None = None) -> None:
    """The time/ε line, one bar per section and an optional small note under them, top
    left (laid out for a 540-px-high frame and scaled to ``img``'s height, as ``fonts``
    are)."""
    from PIL import ImageDraw

    u = img.height / 540.0

    def px(*v: float) -> Any:
        return tuple(round(x * u) for x in v)

    draw = ImageDraw.Draw(img, "RGBA")
    big, small = fonts
    bottom = 50 + 24 * len(rows) + (22 if note else 0) + 6
    draw.rounded_rectangle(px(10, 10, 330, bottom), radius=max(1, round(6 * u)),
                           fill=(255, 255, 255, 215))
    draw.text(px(20, 16), line, font=big, fill=(30, 30, 30))
    for row, (name, share, rgb) in enumerate(rows):
        y = 50 + 24 * row
        draw.text(px(20, y), name, font=small, fill=(60, 60, 60))
        draw.rectangle(px(100, y + 3, 260, y + 17), outline=(170, 170, 170), width=1)
        draw.rectangle(px(100, y + 3, 100 + 160 * share, y + 17), fill=rgb)
        draw.text(px(268, y), f"{share * 100:3.0f} %", font=small, fill=(60, 60, 60))
    if note:
        draw.text(px(20, 50 + 24 * len(rows)), note, font=small, fill=(90, 90, 90))


def _hud_rows(robot: RecordedRobot, activation: Sequence[float]
              ) -> tuple[list[_Row], str | None]:
    """The HUD's bars, every robot alike (issue 25: one vocabulary): each section's
    share of the motion (summing to 100 %, as the page's *Work split*), the
    activations (no percent sign) in the note."""
    shares = shares_percent(activation)
    rows = [(name, p / 100.0, rgb) for name, p, rgb in
            zip(robot.section_names, shares, robot.colors, strict=True)]
    return rows, "activations " + " / ".join(f"{a:.2f}" for a in activation)


class _FrameRenderer:
    """Draws the frames of a clip (see :func:`render_frames`)."""

    def __init__(self, recording: Recording, clip: Clip, size: tuple[int, int]) -> None:
        run = RunMetadata.from_metadata(recording.metadata)
        self.recording, self.clip, self.size = recording, clip, size
        self.robot = recorded_robot(recording.metadata, run.weights)
        self.joint_names = list(run.joint_names)
        # A described robot's decimated meshes, built once and shared by the threads.
        self.described = (None if self.robot.description is None
                          else DescribedRobotMesh(self.robot.description))
        self._local = threading.local()  # per thread: a posable mesh and a depth buffer
        shown = [recording.states[int(i)] for i in clip.indices]
        view = frame_camera(shown, aspect=size[0] / size[1])
        self.camera = Camera(position=view.position, look_at=view.look_at, fov=view.fov,
                             width=size[0] * SUPERSAMPLE, height=size[1] * SUPERSAMPLE)
        self.light = np.array([-0.35, -0.55, 0.76])
        self.light /= np.linalg.norm(self.light)
        self.background = _background(self.camera, view.look_at)
        self.trails = _Trails(recording, session_time(np.array([s.t for s in recording.states])))
        u = size[1] / 540.0
        self.fonts = (_font(max(6, round(20 * u))), _font(max(5, round(15 * u))))

    def frame(self, k: int) -> np.ndarray:
        """Frame ``k`` of the clip, (height, width, 3) uint8 (any thread may call it)."""
        from PIL import Image, ImageDraw

        if not hasattr(self._local, "mesh"):
            self._local.mesh = (self.described if self.described is not None
                                else RobotMesh(self.joint_names))
            self._local.zbuf = np.zeros((self.camera.height, self.camera.width), np.float32)
        mesh, zbuf = self._local.mesh, self._local.zbuf

        cam, t = self.camera, float(self.clip.frame_times[k])
        state = self.recording.states[int(self.clip.indices[k])]
        activation = self.robot.activation(state.eps)
        img = self.background.copy()
        self.trails.draw(ImageDraw.Draw(img), cam, t)
        pixels = np.array(img)
        zbuf.fill(0.0)
        tris, colours, markers = mesh.draw(state, activation, cam, self.light)
        rasterize(pixels, zbuf, cam, tris, colours)
        for centres, rgb, radius in markers:
            _blend_discs(pixels, cam, centres, radius, rgb, 0.45)
        img = Image.fromarray(pixels)
        overlay = ImageDraw.Draw(img)
        _draw_target(overlay, cam, np.asarray(state.p_world_target),
                     np.asarray(state.q_world_target), np.asarray(state.p_world_ee))
        out = img.reduce(SUPERSAMPLE)  # box filter: the mean of each block of pixels
        rows, note = _hud_rows(self.robot, activation)
        # The recording's time (with --start 10 the first frame reads 10.0 s).
        _draw_hud(out, f"t = {t:5.1f} s   ε = {state.eps:.2f}", rows,
                  self.fonts, note)
        return np.asarray(out)


def render_frames(recording: Recording, clip: Clip,
                  size: tuple[int, int] = VIDEO_SIZE) -> Callable[[int], np.ndarray]:
    """A function drawing frame ``k`` of ``clip`` as a (height, width, 3) uint8 image."""
    return _FrameRenderer(recording, clip, size).frame


def _in_order(draw: Callable[[int], np.ndarray], n: int, workers: int) -> Iterator[np.ndarray]:
    """``draw(0), ..., draw(n - 1)``, computed by ``workers`` threads a few frames ahead.

    The renderer's heavy parts (the numba fill, PIL's drawing, numpy's arrays) release
    the GIL, so two threads draw nearly twice as fast as one.
    """
    if workers <= 1:
        yield from (draw(k) for k in range(n))
        return
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="mmteleop-video") as pool:
        pending: deque[Future[np.ndarray]] = deque()
        try:
            for k in range(n):
                pending.append(pool.submit(draw, k))
                if len(pending) > 2 * workers:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:
            for future in pending:
                future.cancel()


def export_video(recording: Recording, out: str | Path, *, fps: float = 30.0,
                 start: float | None = None, end: float | None = None,
                 size: tuple[int, int] = VIDEO_SIZE, progress: Progress | None = None
                 ) -> VideoExport:
    """Render ``recording`` from ``start`` to ``end`` to an H.264 MP4 at ``out``.

    Args:
        recording: The recording (:func:`mmteleop.io.read_recording`).
        out: The MP4 to write (replaced only when the export succeeds).
        fps: Frames per second.
        start: First session time [s] (0: the first recorded state).
        end: Last session time [s]; None: the end of the recording.
        size: Frame (width, height) [px], both even.
        progress: Called with (frames done, frames in all).

    Raises:
        UsageError: imageio-ffmpeg is missing, nothing to export, a bad clip or size, or
            ``out`` cannot be written (no partial file is left).
    """
    ffmpeg = _ffmpeg()
    if size[0] % 2 or size[1] % 2 or min(size) < 16:
        raise UsageError(f"video size must be even and at least 16 px, got {size}")
    clip = Clip.of(recording.states, fps, start, end)
    with atomic_output(out, "video") as tmp:
        draw = render_frames(recording, clip, size)
        workers = max(1, min(4, os.cpu_count() or 1))
        writer = ffmpeg.write_frames(
            str(tmp), size, fps=clip.fps, codec="libx264", pix_fmt_out="yuv420p",
            macro_block_size=2, quality=None, ffmpeg_log_level="error",
            output_params=["-crf", "23", "-preset", "veryfast", "-f", "mp4"])
        writer.send(None)  # start ffmpeg
        try:
            for k, image in enumerate(_in_order(draw, clip.n_frames, workers)):
                writer.send(np.ascontiguousarray(image))
                if progress is not None:
                    progress(k + 1, clip.n_frames)
        finally:
            writer.close()
    path = Path(out)
    return VideoExport(path=path, n_frames=clip.n_frames, fps=clip.fps,
                       duration=clip.duration, width=size[0], height=size[1],
                       n_bytes=path.stat().st_size)
