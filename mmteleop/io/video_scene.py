"""The robot as triangles for the software renderer: its URDF visuals posed at a state,
and the activation ring around the platform, tinted as on the page.

The page's scene (``mmteleop_app.scene``) draws the same URDF through viser; its
colours (platform blue, arm orange, frozen grey) are repeated here because the library
never imports the app.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh
import yourdfpy

from mmteleop.io.raster import Camera, shade
from mmteleop.robot.params import DEFAULT_URDF_PATH
from mmteleop.state import StepState

__all__ = ["ARM_RGB", "FROZEN_RGB", "PLATFORM_RGB", "Marker", "RobotMesh", "tint"]

PLATFORM_RGB = (31, 119, 180)
"""Colour of the platform's activation (as on the page)."""
ARM_RGB = (255, 127, 14)
"""Colour of the arm's activation (as on the page)."""
FROZEN_RGB = (185, 185, 190)
"""Colour of a frozen section (as on the page)."""
MARKER_LINKS = tuple(f"link_{k}" for k in range(2, 9))
"""Links whose origins (arm joints 2..8) carry an activation marker."""
Marker = tuple[np.ndarray, tuple[int, int, int], float]
"""Activation markers: sphere centres (n, 3) [m], their colour, their radius [m]."""


def tint(rgb: Sequence[int], activation: float) -> tuple[int, int, int]:
    """``rgb`` blended towards :data:`FROZEN_RGB` as ``activation`` goes from 1 to 0."""
    a = min(1.0, max(0.0, float(activation)))
    out = np.asarray(FROZEN_RGB, float) * (1.0 - a) + np.asarray(rgb, float) * a
    return (int(out[0]), int(out[1]), int(out[2]))


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) of ``angle`` [rad] about the unit ``axis`` (Rodrigues)."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


class RobotMesh:
    """The robot's URDF visuals as world-frame triangles at a recorded state.

    Args:
        joint_names: Names of the 11 configuration entries ``[x, y, phi, q1..q8]``.
        urdf_path: The URDF (default: the embedded robot).
    """

    def __init__(self, joint_names: Sequence[str], urdf_path: Path | None = None) -> None:
        path = Path(urdf_path or DEFAULT_URDF_PATH)
        self.urdf = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=True)
        names = list(joint_names)
        self._cfg_index = np.array([names.index(n) for n in self.urdf.actuated_joint_names])
        scene = self.urdf.scene
        assert scene is not None
        self.urdf.update_cfg(np.zeros(len(self._cfg_index)))
        by_link: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        for node in scene.graph.nodes_geometry:
            _, geom_name = scene.graph[node]
            mesh = scene.geometry[geom_name]
            if not isinstance(mesh, trimesh.Trimesh):
                continue
            link = scene.graph.transforms.parents[node]
            # The visual in its link's frame, once: posing is then one product per link.
            T = np.linalg.inv(scene.graph.get(link)[0]) @ scene.graph.get(node)[0]
            rgb = np.asarray(mesh.visual.main_color[:3], float) if isinstance(
                mesh.visual, trimesh.visual.ColorVisuals) else np.full(3, 200.0)
            tris = np.asarray(mesh.vertices, float)[np.asarray(mesh.faces)]
            by_link.setdefault(link, []).append(
                (tris @ T[:3, :3].T + T[:3, 3], np.broadcast_to(rgb, (len(tris), 3))))
        self._parts = [(link, np.concatenate([t for t, _ in parts]),
                        np.concatenate([c for _, c in parts])) for link, parts in by_link.items()]
        self._joints = [(j.parent, j.child, j.type, np.asarray(j.origin if j.origin is not None
                                                                 else np.eye(4), float),
                         np.asarray(j.axis if j.axis is not None else [1.0, 0.0, 0.0], float),
                         j.name) for j in self.urdf.robot.joints]
        self._links: dict[str, np.ndarray] = {}
        ring = trimesh.creation.annulus(r_min=0.50, r_max=0.58, height=0.012, sections=48)
        self._ring = np.asarray(ring.vertices, float)[np.asarray(ring.faces)] + [0, 0, 0.008]
        self._base = np.zeros(3)

    def _pose(self, state: StepState) -> None:
        """World transform of every link at ``state``: the URDF's joint origins times the
        joint motions (revolute: about the axis; prismatic: along it), root first."""
        cfg = np.concatenate([state.base, state.q])
        q_of = dict(zip(self.urdf.actuated_joint_names, cfg[self._cfg_index].tolist(),
                        strict=True))
        links = {self.urdf.base_link: np.eye(4)}
        pending = list(self._joints)
        while pending:
            rest = []
            for joint in pending:
                parent, child, kind, origin, axis, name = joint
                if parent not in links:
                    rest.append(joint)
                    continue
                motion = np.eye(4)
                q = q_of.get(name, 0.0)
                if kind == "prismatic":
                    motion[:3, 3] = axis * q
                elif kind in ("revolute", "continuous"):
                    motion[:3, :3] = _axis_angle(axis, q)
                links[child] = links[parent] @ origin @ motion
            if len(rest) == len(pending):
                break  # joints not connected to the root: not drawn
            pending = rest
        self._links = links
        self._base = np.array(state.base, float)

    def joint_points(self) -> np.ndarray:
        """World positions of arm joints 2..8 at the last posed state [m], (7, 3)."""
        return np.array([self._links[link][:3, 3] for link in MARKER_LINKS])

    def draw(self, state: StepState, activation: Sequence[float], camera: Camera,
             light: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[Marker]]:
        """:meth:`triangles` and the arm's joint markers (0.06 m, tinted by the arm's
        activation): the surface :class:`~mmteleop.io.video_robot.DescribedRobotMesh`
        shares."""
        tris, colours = self.triangles(state, (activation[0], activation[1]), camera, light)
        return tris, colours, [(self.joint_points(), tint(ARM_RGB, activation[1]), 0.06)]

    def triangles(self, state: StepState, activation: tuple[float, float], camera: Camera,
                  light: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The robot posed at ``state`` and its activation ring, facing ``camera``.

        Returns:
            Triangles (n, 3, 3) in the world frame [m] and their shaded colours (n, 3)
            uint8; faces turned away from the camera are left out.
        """
        self._pose(state)
        tris, rgbs = [], []
        for link, local, rgb in self._parts:
            T = self._links[link]
            tris.append(local @ T[:3, :3].T + T[:3, 3])
            rgbs.append(rgb)
        ring = self._ring + [self._base[0], self._base[1], 0.0]  # round: no turn needed
        tris.append(ring)
        rgbs.append(np.broadcast_to(np.asarray(tint(PLATFORM_RGB, activation[0]), float),
                                    (len(ring), 3)))
        all_tris = np.concatenate(tris)
        all_rgb = np.concatenate(rgbs)
        normals = np.cross(all_tris[:, 1] - all_tris[:, 0], all_tris[:, 2] - all_tris[:, 0])
        length = np.linalg.norm(normals, axis=1)
        ok = length > 1e-12
        normals[ok] /= length[ok, None]
        facing = np.einsum("ij,ij->i", normals, all_tris.mean(axis=1) - camera.position) < 0.0
        keep = ok & facing
        return all_tris[keep], shade(normals[keep], all_rgb[keep], light)
