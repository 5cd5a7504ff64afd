"""The software rasterizer: the camera projects like a pinhole, triangles cover their
area, and the nearer surface wins whatever the drawing order."""

from __future__ import annotations

import math

import numpy as np

from mmteleop.io.raster import Camera, rasterize, shade


def _camera(w: int = 200, h: int = 100) -> Camera:
    # 1 m above the origin, looking horizontally along +x
    return Camera(position=np.array([0.0, 0.0, 1.0]), look_at=np.array([5.0, 0.0, 1.0]),
                  fov=math.radians(60.0), width=w, height=h)


def test_projection_is_a_pinhole() -> None:
    cam = _camera()
    xy, depth = cam.project(np.array([[5.0, 0.0, 1.0], [2.0, 0.0, 1.0 + 2.0 * math.tan(
        math.radians(30.0))], [2.0, -1.0, 1.0]]))
    np.testing.assert_allclose(xy[0], [100.0, 50.0])  # the look-at point: the centre
    np.testing.assert_allclose(xy[1], [100.0, 0.0], atol=1e-9)  # top edge of the fov
    f = 50.0 / math.tan(math.radians(30.0))
    np.testing.assert_allclose(xy[2], [100.0 + f * 1.0 / 2.0, 50.0])  # -y is to the right
    np.testing.assert_allclose(depth, [5.0, 2.0, 2.0])


def _quad(x: float, half: float, rgb: int) -> tuple[np.ndarray, np.ndarray]:
    """A square facing the camera at distance ``x``, as two triangles."""
    a, b, c, d = ([x, -half, 1 - half], [x, half, 1 - half], [x, half, 1 + half],
                  [x, -half, 1 + half])
    tris = np.array([[a, b, c], [a, c, d]], float)
    return tris, np.full((2, 3), rgb, np.uint8)


def test_coverage_matches_the_projected_area() -> None:
    cam = _camera()
    img = np.zeros((100, 200, 3), np.uint8)
    zbuf = np.zeros((100, 200), np.float32)
    tris, cols = _quad(4.0, 0.5, 255)
    rasterize(img, zbuf, cam, tris, cols)
    f = 50.0 / math.tan(math.radians(30.0))
    side = f * 1.0 / 4.0  # a 1 m square at 4 m [px]
    covered = int((img[:, :, 0] == 255).sum())
    assert abs(covered - side * side) < 4 * side  # within the boundary pixels
    assert zbuf.max() == np.float32(1 / 4.0)


def test_nearer_surface_wins_in_either_order() -> None:
    cam = _camera()
    near, near_c = _quad(3.0, 0.2, 200)
    far, far_c = _quad(4.0, 0.5, 100)
    shots = []
    for order in ((near, near_c, far, far_c), (far, far_c, near, near_c)):
        img = np.zeros((100, 200, 3), np.uint8)
        zbuf = np.zeros((100, 200), np.float32)
        rasterize(img, zbuf, cam, order[0], order[1])
        rasterize(img, zbuf, cam, order[2], order[3])
        shots.append(img)
    np.testing.assert_array_equal(shots[0], shots[1])
    # the near square is 12 px wide, the far one 22
    assert shots[0][50, 100, 0] == 200 and shots[0][50, 100 + 8, 0] == 100


def test_behind_the_camera_is_not_drawn() -> None:
    cam = _camera()
    img = np.zeros((100, 200, 3), np.uint8)
    tris, cols = _quad(-3.0, 0.5, 255)
    rasterize(img, np.zeros((100, 200), np.float32), cam, tris, cols)
    assert img.max() == 0


def test_shade_is_brighter_towards_the_light() -> None:
    light = np.array([0.0, 0.0, 1.0])
    out = shade(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
                np.full((3, 3), 100.0), light)
    assert out[0, 0] > out[2, 0] > out[1, 0]  # key light > fill > side
    assert out[0, 0] == 105  # 100 * (0.45 + 0.6)
