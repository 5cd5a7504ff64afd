"""A path that fades with age, drawn in chunks so that only what changed is sent.

Redrawing a 20-s path of 400 segments ten times a second costs every viewer ~120 kB/s
per path, although only its newest end moves. Here the path is cut into chunks of
:data:`CHUNK_SECONDS` of absolute time, each its own line-segment node: a chunk is
sent again only when its samples change (the newest chunk, as it grows) or when its
fade step changes (once per chunk period). Each chunk has one colour, from the robot's
colour (new) towards the background (old), in steps of one chunk.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import viser

from .decimate import bucket_starts

CHUNK_SECONDS = 2.0
"""Length of one chunk of a trail [s] (the fade's step)."""
BACKGROUND_RGB = np.array([240.0, 240.0, 240.0])
"""The page's background colour, which old trail segments fade into."""
FADE = 0.9
"""How far towards the background a segment ``window`` old has faded (0..1)."""


def fade_rgb(rgb: Sequence[int], age: float, window: float) -> tuple[int, int, int]:
    """``rgb`` faded towards :data:`BACKGROUND_RGB` by ``age`` / ``window`` (clipped)
    times :data:`FADE`."""
    a = min(1.0, max(0.0, age / max(window, 1e-6))) * FADE
    c = np.asarray(rgb, float) * (1.0 - a) + BACKGROUND_RGB * a
    return (int(round(c[0])), int(round(c[1])), int(round(c[2])))


def _still_shown(shown: tuple[Any, ...], wanted: tuple[Any, ...]) -> bool:
    """True if a chunk drawn with signature ``shown`` (first and last sample time,
    colour) needs no update for ``wanted``: the same, or only its oldest samples gone
    (the oldest chunk, which is nearly faded out, keeps them until it goes)."""
    return bool(shown[1] == wanted[1] and shown[2] == wanted[2] and shown[0] <= wanted[0])


class FadingTrail:
    """A fading path in the scene, sent chunk by chunk.

    Args:
        scene: Where to draw it (``server.scene``: shared by all clients).
        name: Scene node name of the trail; chunks are its children.
        rgb: Colour of the newest part.
        thickness: Line thickness [px].
        window: Age at which the path has faded out [s].
        chunk: Length of one chunk [s].
    """

    def __init__(self, scene: viser.SceneApi, name: str, rgb: Sequence[int],
                 thickness: float, window: float = 20.0,
                 chunk: float = CHUNK_SECONDS) -> None:
        self._scene = scene
        self.name = name
        self.rgb = (int(rgb[0]), int(rgb[1]), int(rgb[2]))
        self.thickness = float(thickness)
        self.window = float(window)
        self.chunk = float(chunk)
        self._nodes: list[Any] = []  # every chunk node made so far
        self._shown: dict[int, tuple[Any, tuple[Any, ...]]] = {}  # chunk -> (node, signature)
        self.visible = False

    def update(self, points: np.ndarray, t: np.ndarray) -> None:
        """Show the path through ``points`` (n, 3) [m] sampled at ``t`` (n,) [s]."""
        n = int(t.shape[0])
        wanted = self._chunks(np.asarray(points, dtype=np.float32), np.asarray(t, float)) \
            if n >= 2 else {}
        for key in [k for k in self._shown if k not in wanted]:
            node, _ = self._shown.pop(key)
            node.visible = False
        spare = [nd for nd in self._nodes if all(nd is not v[0] for v in self._shown.values())]
        for key, (sig, pts, rgb) in wanted.items():
            shown = self._shown.get(key)
            if shown is not None and _still_shown(shown[1], sig):
                continue
            node = shown[0] if shown is not None else (spare.pop() if spare else self._new())
            colors = np.broadcast_to(np.asarray(rgb, np.uint8), pts.shape).copy()
            if shown is not None and shown[1][:2] == sig[:2]:
                node.colors = colors  # same samples, a new fade step
            else:
                node.points, node.colors = pts, colors
            if not node.visible:
                node.visible = True
            self._shown[key] = (node, sig)
        self.visible = bool(wanted)

    def _chunks(self, points: np.ndarray, t: np.ndarray,
                ) -> dict[int, tuple[tuple[Any, ...], np.ndarray, tuple[int, int, int]]]:
        """Each chunk of the path: its signature (what, if changed, must be sent
        again), its segments (m, 2, 3) and its colour."""
        n = int(t.shape[0])
        starts = bucket_starts(t, self.chunk)
        t_end = float(t[-1])
        out = {}
        for i, s in enumerate(starts.tolist()):
            e = int(starts[i + 1]) + 1 if i + 1 < len(starts) else n  # + the next chunk's first
            if e - s < 2:
                continue
            key = math.floor(float(t[s]) / self.chunk)
            steps = math.floor((t_end - float(t[e - 1])) / self.chunk + 1e-9)
            rgb = fade_rgb(self.rgb, steps * self.chunk, self.window)
            seg = np.stack([points[s:e - 1], points[s + 1:e]], axis=1)
            out[key] = ((float(t[s]), float(t[e - 1]), rgb), seg, rgb)
        return out

    def _new(self) -> Any:
        node = self._scene.add_line_segments(
            f"{self.name}/{len(self._nodes)}", points=np.zeros((1, 2, 3), np.float32),
            colors=self.rgb, thickness=self.thickness, visible=False,
        )
        self._nodes.append(node)
        return node

    @property
    def segment_count(self) -> int:
        """Segments drawn now (over every visible chunk)."""
        return sum(int(node.points.shape[0]) for node, _ in self._shown.values())

    def hide(self) -> None:
        """Hide the whole path."""
        self.update(np.zeros((0, 3)), np.zeros(0))
