"""A small software renderer: flat-shaded triangles through a pinhole camera, z-buffered.

The robot is URDF primitives (boxes, cylinders, spheres: :mod:`mmteleop.robot.visuals`),
a few thousand triangles. Filling them with a depth buffer in a numba kernel takes a
few milliseconds a frame on one CPU core, with no GPU, no OpenGL library and no
dependency beyond the core ones; :class:`Camera` projects like three.js's perspective
camera (vertical field of view, z up), so a point lands on the same pixel as in the
HTML export.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["Camera", "rasterize", "shade"]

NEAR = 0.05
"""Triangles with a vertex nearer to the camera than this [m] are not drawn."""


@dataclass(frozen=True)
class Camera:
    """A perspective camera looking from ``position`` at ``look_at``, world z up.

    Attributes:
        position: Camera centre, world frame [m], (3,).
        look_at: Point at the image centre, world frame [m], (3,).
        fov: Vertical field of view [rad].
        width: Image width [px].
        height: Image height [px].
    """

    position: np.ndarray
    look_at: np.ndarray
    fov: float
    width: int
    height: int

    def axes(self) -> np.ndarray:
        """Rows: the camera's right, up and forward unit vectors in the world frame, (3, 3)."""
        forward = np.asarray(self.look_at, float) - np.asarray(self.position, float)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        return np.stack([right, np.cross(right, forward), forward])

    def project(self, p_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (n, 2) (x right, y down, pixel centres at +0.5) and depth
        along the view axis (n,) [m] of points ``p_world`` (n, 3)."""
        d = (np.asarray(p_world, float).reshape(-1, 3) - self.position) @ self.axes().T
        depth = d[:, 2]
        f = 0.5 * self.height / math.tan(self.fov / 2.0)
        safe = np.where(depth > 1e-9, depth, 1e-9)
        xy = np.column_stack([0.5 * self.width + f * d[:, 0] / safe,
                              0.5 * self.height - f * d[:, 1] / safe])
        return xy, depth


def shade(normals: np.ndarray, rgb: np.ndarray, light: np.ndarray) -> np.ndarray:
    """Flat shading of faces: ambient 0.45 plus 0.6 of the Lambert term of a key light
    and 0.15 of a fill light from the opposite side.

    Args:
        normals: Unit face normals, world frame, (n, 3).
        rgb: Base colours, (n, 3), 0..255.
        light: Unit direction towards the key light, world frame, (3,).

    Returns:
        Shaded colours, (n, 3) uint8.
    """
    lit = normals @ light
    k = 0.45 + 0.6 * np.clip(lit, 0.0, None) + 0.15 * np.clip(-lit, 0.0, None)
    return np.clip(rgb * k[:, None], 0.0, 255.0).astype(np.uint8)


@njit(cache=True, nogil=True)
def _fill(xy: np.ndarray, inv_z: np.ndarray, colors: np.ndarray, zbuf: np.ndarray,
          img: np.ndarray) -> None:  # pragma: no cover - compiled
    h, w = zbuf.shape
    for t in range(xy.shape[0]):
        x0, y0 = xy[t, 0, 0], xy[t, 0, 1]
        x1, y1 = xy[t, 1, 0], xy[t, 1, 1]
        x2, y2 = xy[t, 2, 0], xy[t, 2, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if abs(area) < 1e-12:
            continue
        lo_x = max(0, int(math.floor(min(x0, x1, x2))))
        hi_x = min(w - 1, int(math.ceil(max(x0, x1, x2))))
        lo_y = max(0, int(math.floor(min(y0, y1, y2))))
        hi_y = min(h - 1, int(math.ceil(max(y0, y1, y2))))
        z0, z1, z2 = inv_z[t, 0], inv_z[t, 1], inv_z[t, 2]
        r, g, b = colors[t, 0], colors[t, 1], colors[t, 2]
        for py in range(lo_y, hi_y + 1):
            cy = py + 0.5
            for px in range(lo_x, hi_x + 1):
                cx = px + 0.5
                w0 = ((x1 - cx) * (y2 - cy) - (x2 - cx) * (y1 - cy)) / area
                w1 = ((x2 - cx) * (y0 - cy) - (x0 - cx) * (y2 - cy)) / area
                w2 = 1.0 - w0 - w1
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                z = w0 * z0 + w1 * z1 + w2 * z2  # 1/depth is linear in screen space
                if z > zbuf[py, px]:
                    zbuf[py, px] = z
                    img[py, px, 0] = r
                    img[py, px, 1] = g
                    img[py, px, 2] = b


def rasterize(img: np.ndarray, zbuf: np.ndarray, camera: Camera, triangles: np.ndarray,
              colors: np.ndarray) -> None:
    """Draw ``triangles`` into ``img`` where they are nearer than ``zbuf`` holds.

    Args:
        img: The image, (height, width, 3) uint8, drawn into.
        zbuf: Inverse depth of what ``img`` shows [1/m], (height, width) float32; 0 for
            the background. Updated.
        camera: The camera (its size is the image's).
        triangles: Vertices, world frame [m], (n, 3, 3).
        colors: Flat colour of each triangle, (n, 3) uint8.
    """
    if len(triangles) == 0:
        return
    xy, depth = camera.project(triangles.reshape(-1, 3))
    depth = depth.reshape(-1, 3)
    keep = np.all(depth > NEAR, axis=1)
    _fill(np.ascontiguousarray(xy.reshape(-1, 3, 2)[keep]),
          np.ascontiguousarray(1.0 / depth[keep], dtype=np.float32),
          np.ascontiguousarray(colors[keep]),
          zbuf, img)
