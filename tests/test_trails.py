"""The chunked fading trail (app/mmteleop_app/trails.py): the chunks draw the whole
path, and only what changed is sent again."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mmteleop_app.trails import BACKGROUND_RGB, FadingTrail, fade_rgb


class _Node:
    """A line-segment node that records what is assigned to it."""

    def __init__(self) -> None:
        self.sent: list[str] = []
        self.points = np.zeros((1, 2, 3), np.float32)
        self.colors = np.zeros((1, 2, 3), np.uint8)
        self.visible = False

    def __setattr__(self, name: str, value: Any) -> None:
        if name != "sent" and "sent" in self.__dict__:
            self.sent.append(name)
        object.__setattr__(self, name, value)


class _Scene:
    def __init__(self) -> None:
        self.nodes: list[_Node] = []

    def add_line_segments(self, name: str, **_: Any) -> _Node:
        node = _Node()
        self.nodes.append(node)
        return node


def _path(n: int, rate: float = 20.0, t0: float = 100.3) -> tuple[np.ndarray, np.ndarray]:
    t = t0 + np.arange(n) / rate
    return np.column_stack([np.cos(t), np.sin(t), 0.1 * t]), t


def _drawn(scene: _Scene) -> list[tuple[float, ...]]:
    segs = [s for n in scene.nodes if n.visible for s in n.points.reshape(-1, 6).tolist()]
    return sorted(tuple(round(v, 5) for v in s) for s in segs)


def test_the_chunks_draw_every_segment_of_the_path_once() -> None:
    scene = _Scene()
    trail = FadingTrail(scene, "/t", (31, 119, 180), 0.01)  # type: ignore[arg-type]
    p, t = _path(400)
    trail.update(p, t)
    pf = p.astype(np.float32)
    expected = sorted(tuple(round(float(v), 5) for v in np.concatenate([a, b]))
                      for a, b in zip(pf[:-1], pf[1:]))
    assert _drawn(scene) == expected
    assert trail.segment_count == 399
    assert len(scene.nodes) in (10, 11)  # 20 s in 2-s chunks (+ a partial one)


def test_a_new_sample_resends_only_the_newest_chunk() -> None:
    scene = _Scene()
    trail = FadingTrail(scene, "/t", (31, 119, 180), 0.01)  # type: ignore[arg-type]
    p, t = _path(401)
    trail.update(p[:400], t[:400])
    for node in scene.nodes:
        node.sent.clear()
    trail.update(p[1:401], t[1:401])  # the window scrolls by one sample
    touched = [n for n in scene.nodes if n.sent]
    assert len(touched) == 1 and "points" in touched[0].sent


def test_older_chunks_fade_towards_the_background_in_steps() -> None:
    scene = _Scene()
    trail = FadingTrail(scene, "/t", (200, 0, 0), 0.01, window=20.0)  # type: ignore[arg-type]
    p, t = _path(400)
    trail.update(p, t)
    shown = sorted((n for n in scene.nodes if n.visible), key=lambda n: -n.points[0, 0, 2])
    reds = [int(n.colors[0, 0, 0]) for n in shown]
    assert reds[0] == 200 and reds == sorted(reds)  # newest first, then paler
    greens = [int(n.colors[0, 0, 1]) for n in shown]
    assert greens[0] == 0 and greens[-1] > 150  # towards the background's 240
    assert fade_rgb((200, 0, 0), 20.0, 20.0) == tuple(
        round(200 * 0.1 + BACKGROUND_RGB[0] * 0.9) if k == 0 else round(BACKGROUND_RGB[k] * 0.9)
        for k in range(3))


def test_a_fade_step_sends_colours_only() -> None:
    scene = _Scene()
    trail = FadingTrail(scene, "/t", (200, 0, 0), 0.01)  # type: ignore[arg-type]
    p, t = _path(441)
    trail.update(p[:400], t[:400])
    for node in scene.nodes:
        node.sent.clear()
    trail.update(p[40:440], t[40:440])  # two seconds later: every chunk one step older
    recoloured = [n for n in scene.nodes if "colors" in n.sent and "points" not in n.sent]
    assert len(recoloured) >= 8


def test_hide_and_too_short() -> None:
    scene = _Scene()
    trail = FadingTrail(scene, "/t", (1, 2, 3), 0.01)  # type: ignore[arg-type]
    p, t = _path(50)
    trail.update(p, t)
    assert trail.visible and trail.segment_count == 49
    trail.hide()
    assert not trail.visible and trail.segment_count == 0
    assert not any(n.visible for n in scene.nodes)
    trail.update(p[:1], t[:1])
    assert not trail.visible


@pytest.mark.parametrize("jump", [-30.0, 500.0])
def test_a_seek_redraws_the_path_it_jumps_to(jump: float) -> None:
    scene = _Scene()
    trail = FadingTrail(scene, "/t", (1, 2, 3), 0.01)  # type: ignore[arg-type]
    p, t = _path(400)
    trail.update(p, t)
    trail.update(p[:200], t[:200] + jump)
    assert trail.segment_count == 199
    assert len(scene.nodes) <= 12  # nodes are reused
