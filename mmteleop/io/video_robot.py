"""A described robot (docs/robots.md) as triangles for the software renderer.

Its URDF's visuals (meshes and primitives, loaded with yourdfpy:
:func:`~mmteleop.io.urdf_meshes.load_robot_urdf`; a missing mesh file is left out with
one log line) are decimated once to :data:`~mmteleop.io.mesh_decimate.TRIANGLE_BUDGET`
triangles in all and posed at each recorded state: the section joints from ``q``, the
base from ``base`` (a URDF without base joints hangs under the base pose), every other
joint at its home value (mimic joints follow theirs). As on the page: an activation
ring around a moving base and a marker at every section joint, tinted by ε.

Mesh winding is not trusted (decimation and some URDF meshes flip faces): every
triangle is drawn, shaded on the side that faces the camera, and the depth buffer
hides the back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import trimesh

from mmteleop.io.mesh_decimate import TRIANGLE_BUDGET, decimate_to, share_budget
from mmteleop.io.raster import Camera, shade
from mmteleop.io.recorded_robot import section_rgb
from mmteleop.io.urdf_meshes import load_robot_urdf
from mmteleop.io.video_scene import Marker, tint
from mmteleop.robot.description import RobotDescription
from mmteleop.state import StepState

__all__ = ["DescribedRobotMesh"]

_GREY = np.array([200.0, 200.0, 200.0])


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation (3, 3) by ``angle`` [rad] about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def _colour(mesh: trimesh.Trimesh) -> np.ndarray:
    """A mesh's one colour (RGB, 0..255): its URDF material's, else a light grey."""
    visual = mesh.visual
    try:
        if isinstance(visual, trimesh.visual.ColorVisuals):
            return np.asarray(visual.main_color[:3], float)
        material = getattr(visual, "material", None)
        if material is not None:
            return np.asarray(material.main_color[:3], float)
    except (AttributeError, IndexError, TypeError, ValueError):
        pass
    return _GREY


class DescribedRobotMesh:
    """A described robot's visuals, decimated, posable at any recorded state.

    Holds no per-frame state: one instance serves every drawing thread.

    Args:
        description: The robot.
        budget: Triangles of all its visuals together.
    """

    def __init__(self, description: RobotDescription, budget: int = TRIANGLE_BUDGET) -> None:
        self.description = description
        urdf = load_robot_urdf(description)
        self.root = urdf.base_link
        scene = urdf.scene
        visuals: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, float]] = []
        if scene is not None:
            for node in scene.graph.nodes_geometry:
                _, geom_name = scene.graph[node]
                mesh = scene.geometry[geom_name]
                if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                    continue
                link = scene.graph.transforms.parents[node]
                # The visual in its link's frame: posing is then one product per link.
                T = np.linalg.inv(scene.graph.get(link)[0]) @ scene.graph.get(node)[0]
                v = np.asarray(mesh.vertices, float) @ T[:3, :3].T + T[:3, 3]
                visuals.append((link, v, np.asarray(mesh.faces), _colour(mesh),
                                float(mesh.area)))
        self.n_source = sum(len(f) for _, _, f, _, _ in visuals)
        shares = share_budget(np.array([len(f) for _, _, f, _, _ in visuals], np.int64),
                              np.array([a for *_, a in visuals]), budget)
        by_link: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        for (link, v, f, rgb, _), share in zip(visuals, shares, strict=True):
            dv, df = decimate_to(v, f, int(share))
            if len(df):
                by_link.setdefault(link, []).append((dv[df], np.broadcast_to(rgb, (len(df), 3))))
        self._parts = [(link, np.concatenate([t for t, _ in p]), np.concatenate([c for _, c in p]))
                       for link, p in by_link.items()]
        self.n_triangles = sum(len(t) for _, t, _ in self._parts)
        self._joints = [
            (j.parent, j.child, j.type, np.asarray(j.origin if j.origin is not None
                                                  else np.eye(4), float),
             np.asarray(j.axis if j.axis is not None else [1.0, 0.0, 0.0], float), j.name,
             None if j.mimic is None else (j.mimic.joint, float(j.mimic.multiplier or 1.0),
                                           float(j.mimic.offset or 0.0)))
            for j in urdf.robot.joints]
        self._home = description.home_map
        self.colors = section_rgb(len(description.section_sizes))
        first = 0 if description.base_kind == "fixed" else 1
        child = {j.name: j.child for j in urdf.robot.joints}
        self._markers = [(child[joint], i) for i, section in enumerate(description.sections,
                                                                      start=first)
                         for joint in section.joints if joint in child]
        ring = trimesh.creation.annulus(r_min=0.45, r_max=0.52, height=0.012, sections=48)
        self._ring = (np.asarray(ring.vertices, float)[np.asarray(ring.faces)]
                      + [0.0, 0.0, 0.008]) if first else np.zeros((0, 3, 3))

    def _values(self, state: StepState) -> dict[str, float]:
        """Every joint's position at ``state``: section joints from ``q``, the URDF's
        own base joints from ``base``, the others at home; mimic joints follow."""
        desc = self.description
        values = dict(self._home)
        values.update(zip(desc.joints, np.asarray(state.q, float).tolist(), strict=False))
        values.update(zip(desc.base_joints, np.asarray(state.base, float).tolist(),
                          strict=False))
        for _, _, _, _, _, name, mimic in self._joints:
            if mimic is not None:
                values[name] = mimic[1] * values.get(mimic[0], 0.0) + mimic[2]
        return values

    def link_poses(self, state: StepState) -> dict[str, np.ndarray]:
        """World transform (4, 4) of every link at ``state``, the root's first."""
        root = np.eye(4)
        if not self.description.base_joints and self.description.base_kind != "fixed":
            x, y, phi = (float(v) for v in state.base[:3])
            root[:3, :3] = _rotation(np.array([0.0, 0.0, 1.0]), phi)
            root[:3, 3] = (x, y, 0.0)
        values = self._values(state)
        links = {self.root: root}
        pending = list(self._joints)
        while pending:
            rest = []
            for joint in pending:
                parent, child, kind, origin, axis, name, _ = joint
                if parent not in links:
                    rest.append(joint)
                    continue
                motion = np.eye(4)
                q = values.get(name, 0.0)
                if kind == "prismatic":
                    motion[:3, 3] = axis * q
                elif kind in ("revolute", "continuous"):
                    motion[:3, :3] = _rotation(axis / np.linalg.norm(axis), q)
                links[child] = links[parent] @ origin @ motion
            if len(rest) == len(pending):
                break  # joints not connected to the root: not drawn
            pending = rest
        return links

    def draw(self, state: StepState, activation: Sequence[float], camera: Camera,
             light: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[Marker]]:
        """The robot posed at ``state`` with its activation ring, and its joint markers.

        Returns:
            Triangles (n, 3, 3) in the world frame [m], their shaded colours (n, 3)
            uint8, and the markers of each section joint (tinted by ``activation``).
        """
        links = self.link_poses(state)
        tris, rgbs = [], []
        for link, local, rgb in self._parts:
            T = links.get(link)
            if T is not None:
                tris.append(local @ T[:3, :3].T + T[:3, 3])
                rgbs.append(rgb)
        if len(self._ring):
            base = np.asarray(state.base, float)
            tris.append(self._ring + [base[0], base[1], 0.0])  # round: no turn needed
            rgbs.append(np.broadcast_to(np.asarray(tint(self.colors[0], activation[0]), float),
                                        (len(self._ring), 3)))
        if not tris:
            return np.zeros((0, 3, 3)), np.zeros((0, 3), np.uint8), self._marker_list(
                links, activation)
        all_tris, all_rgb = np.concatenate(tris), np.concatenate(rgbs)
        normals = np.cross(all_tris[:, 1] - all_tris[:, 0], all_tris[:, 2] - all_tris[:, 0])
        length = np.linalg.norm(normals, axis=1)
        ok = length > 1e-15
        normals = normals[ok] / length[ok, None]
        all_tris, all_rgb = all_tris[ok], all_rgb[ok]
        away = np.einsum("ij,ij->i", normals, all_tris.mean(axis=1) - camera.position) > 0.0
        normals[away] *= -1.0  # two-sided: lit on the side the camera sees
        return all_tris, shade(normals, all_rgb, light), self._marker_list(links, activation)

    def _marker_list(self, links: dict[str, Any], activation: Sequence[float]) -> list[Marker]:
        out: list[Marker] = []
        for i in sorted({i for _, i in self._markers}):
            points = np.array([links[c][:3, 3] for c, j in self._markers if j == i and c in links])
            if len(points):
                out.append((points, tint(self.colors[i], activation[i]), 0.05))
        return out
