"""Fewer triangles for the software renderer: vertex-clustering decimation, in numpy.

A robot's meshes (TIAGo's: 114 000 triangles) are far more than a 960×540 flat-shaded
frame can show; :mod:`mmteleop.io.raster` fills every triangle it is given. They are
reduced once, before the first frame, to a budget for the whole robot
(:data:`TRIANGLE_BUDGET`), shared among the meshes in proportion to their surface area
(a large part keeps more triangles than a small, finely tessellated one).

Why vertex clustering (Rossignac and Borrel, 1993) and not quadric edge collapse:
trimesh's ``simplify_quadric_decimation`` needs the ``fast-simplification`` package,
which is not a dependency of mmteleop; clustering is 30 lines of numpy, never fails on
a mesh that is not watertight or manifold, and its loss (small features merged into a
cell, a few holes in thin parts) is not visible at the video's size. Each mesh's grid is
the finest whose clustered mesh fits the mesh's share (a bisection on the cell size).
"""

from __future__ import annotations

import numpy as np

__all__ = ["TRIANGLE_BUDGET", "cluster_vertices", "decimate_to", "share_budget"]

TRIANGLE_BUDGET = 20_000
"""Triangles of a described robot's meshes in the video, all meshes together."""
_MIN_SHARE = 12
"""Triangles every mesh keeps at least (if it has them): a small part stays visible."""


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Merge the vertices in each cube of edge ``cell`` [m] into their mean.

    Faces whose corners fall into fewer than three cells vanish, and of faces made of
    the same three cells one is kept (the winding of the first).

    Args:
        vertices: (n, 3) positions.
        faces: (m, 3) vertex indices.
        cell: Edge of the grid's cubes [m], > 0.

    Returns:
        The clustered vertices (k, 3) and faces (l, 3).
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    keys = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
    _, cluster = np.unique(keys, axis=0, return_inverse=True)
    cluster = cluster.reshape(-1)
    n = int(cluster.max()) + 1 if len(cluster) else 0
    count = np.bincount(cluster, minlength=n).astype(float)
    merged = np.column_stack([np.bincount(cluster, weights=v[:, k], minlength=n)
                              for k in range(3)]) / np.maximum(count, 1.0)[:, None]
    g = cluster[f]
    ok = (g[:, 0] != g[:, 1]) & (g[:, 1] != g[:, 2]) & (g[:, 0] != g[:, 2])
    g = g[ok]
    _, first = np.unique(np.sort(g, axis=1), axis=0, return_index=True)
    return merged, g[np.sort(first)]


def decimate_to(vertices: np.ndarray, faces: np.ndarray, max_faces: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with at most ``max_faces`` triangles (itself if it has no more).

    The cell size is bisected (16 steps) between a 1/2048 of the mesh's largest extent
    and the whole extent for the finest grid whose clustered mesh fits.
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    if len(f) <= max_faces:
        return v, f
    if max_faces <= 0 or len(v) == 0:
        return v[:0], f[:0]
    extent = float(np.max(v.max(axis=0) - v.min(axis=0)))
    if extent <= 0.0:
        return v[:0], f[:0]
    lo, hi = np.log(extent / 2048.0), np.log(extent)  # log cell sizes: too fine, coarse
    best = (v[:0], f[:0])
    for _ in range(16):
        mid = 0.5 * (lo + hi)
        cv, cf = cluster_vertices(v, f, float(np.exp(mid)))
        if len(cf) <= max_faces:
            best, hi = (cv, cf), mid
        else:
            lo = mid
    return best


def share_budget(face_counts: np.ndarray, areas: np.ndarray, budget: int = TRIANGLE_BUDGET
                 ) -> np.ndarray:
    """Each mesh's share of ``budget`` triangles: in proportion to its area, never more
    than it has, at least :data:`_MIN_SHARE` (or all it has); the shares sum to at
    most ``budget`` whenever the minimum shares fit in it.

    Args:
        face_counts: Triangles of each mesh, (n,).
        areas: Surface area of each mesh [m²], (n,).
        budget: Triangles in all.
    """
    n = np.asarray(face_counts, np.int64)
    a = np.maximum(np.asarray(areas, float), 0.0)
    if n.sum() <= budget:
        return n.copy()
    floor = np.minimum(n, _MIN_SHARE)
    rest = budget - int(floor.sum())
    if rest <= 0 or a.sum() <= 0.0:
        return floor
    lo, hi = 0.0, float(n.max()) / max(float(a[a > 0].min()), 1e-12) if np.any(a > 0) else 0.0
    for _ in range(60):  # the largest scale whose capped shares fit in what is left
        mid = 0.5 * (lo + hi)
        if np.minimum(n - floor, np.floor(mid * a)).sum() <= rest:
            lo = mid
        else:
            hi = mid
    return floor + np.minimum(n - floor, np.floor(lo * a)).astype(np.int64)
