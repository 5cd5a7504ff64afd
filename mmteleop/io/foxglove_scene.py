"""The ``foxglove.SceneUpdate`` messages of a robot: its URDF shapes, its meshes, a target.

Two scenes, both of frame-locked, never-expiring entities (one per link, in the link's
frame, so that ``/tf`` alone moves them):

* :func:`shape_scene`: the URDF's boxes, cylinders and spheres, and the target marker
  (axes and a ball) — small, sent on ``/scene`` every second so that a seek finds it;
* :func:`mesh_scene`: the URDF's meshes as model primitives with the mesh embedded
  (``data`` + ``media_type``): an STL converted to glTF binary
  (:mod:`mmteleop.io.mesh_glb`: right side up whatever the viewer's *mesh up axis*, a
  quarter of the bytes), a COLLADA, OBJ or GLB file as it is. Sent once on a topic of
  its own (Foxglove's entities are per topic, and a seek restores the last message of
  each topic), so the bytes are in a file once, not every second. A mesh that cannot be
  read or converted keeps a ``file://`` URL (drawn only on the machine that has it).

``package://`` paths resolve from a description's package folders (as the page's robot
scene does). The converted meshes are cached per file for the process.
"""

from __future__ import annotations

import base64
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.io.mesh_glb import GLB_MEDIA_TYPE, glb_from_stl
from mmteleop.quaternion import quat_from_matrix
from mmteleop.robot.tree import LinkShape, RobotTree

__all__ = ["TARGET_FRAME", "mesh_scene", "resolve_mesh", "restamp", "shape_scene", "time_dict",
           "vector"]

TARGET_FRAME = "target"
"""Frame of the desired pose ``x_rd``, child of the URDF's root."""
_FOREVER = {"sec": 0, "nsec": 0}
_TARGET_AXIS_LENGTH = 0.15
_TARGET_RGBA = (1.0, 0.55, 0.0, 0.6)
_RAW_MEDIA_TYPES = {".dae": "model/vnd.collada+xml", ".obj": "model/obj",
                    ".glb": GLB_MEDIA_TYPE}
_NEED_PER_MESH = 0.02
"""About how long reading and converting one mesh holds the GIL [s] (TIAGo's largest)."""
_cache: dict[tuple[str, int, int], tuple[str, str]] = {}
_cache_lock = threading.Lock()


def time_dict(log_time: int) -> dict[str, int]:
    """A Foxglove ``time`` of ``log_time`` [ns]."""
    return {"sec": log_time // 10**9, "nsec": log_time % 10**9}


def vector(v: Sequence[float] | np.ndarray) -> dict[str, float]:
    """A ``foxglove.Vector3``."""
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat_xyzw(R: np.ndarray) -> dict[str, float]:
    w, x, y, z = quat_from_matrix(R).tolist()
    return {"x": x, "y": y, "z": z, "w": w}


def _pose(T: np.ndarray) -> dict[str, Any]:
    return {"position": vector(T[:3, 3]), "orientation": _quat_xyzw(T[:3, :3])}


def _colour(rgba: Sequence[float]) -> dict[str, float]:
    return {"r": float(rgba[0]), "g": float(rgba[1]), "b": float(rgba[2]), "a": float(rgba[3])}


def _entity(log_time: int, frame: str, entity_id: str) -> dict[str, Any]:
    """An empty, frame-locked, never-expiring ``foxglove.SceneEntity``."""
    return {
        "timestamp": time_dict(log_time), "frame_id": frame, "id": entity_id,
        "lifetime": _FOREVER, "frame_locked": True, "metadata": [], "arrows": [],
        "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [],
        "texts": [], "models": [],
    }


def resolve_mesh(filename: str, urdf_dir: Path, package_dirs: Sequence[str] = ()) -> Path:
    """The file a URDF's mesh ``filename`` names (it may not exist).

    ``package://PKG/PATH`` is looked up under each of ``package_dirs`` as ``PKG/PATH``
    and as ``PATH``, ``file://`` and relative paths against ``urdf_dir``.
    """
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        tail = rest.split("/", 1)[-1]
        for folder in package_dirs or (str(urdf_dir),):
            for candidate in (Path(folder) / rest, Path(folder) / tail):
                if candidate.is_file():
                    return candidate
        return urdf_dir / tail
    path = Path(filename.removeprefix("file://"))
    return path if path.is_absolute() else urdf_dir / path


def _embedded(path: Path) -> tuple[str, str] | None:
    """``(media type, base64 data)`` of the mesh at ``path``, or None if it cannot be."""
    suffix = path.suffix.lower()
    if suffix != ".stl" and suffix not in _RAW_MEDIA_TYPES:
        return None
    try:
        st = path.stat()
        key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
        with _cache_lock:
            hit = _cache.get(key)
        if hit is not None:
            return hit
        data = glb_from_stl(path) if suffix == ".stl" else path.read_bytes()
    except (OSError, ValueError):
        return None
    media_type = GLB_MEDIA_TYPE if suffix == ".stl" else _RAW_MEDIA_TYPES[suffix]
    value = (media_type, base64.b64encode(data).decode("ascii"))
    with _cache_lock:
        _cache[key] = value
    return value


def _add_shape(entity: dict[str, Any], shape: LinkShape, urdf_dir: Path,
               package_dirs: Sequence[str] = (), pace: Callable[[float], object] | None = None
               ) -> None:
    pose, colour = _pose(shape.T_link_shape), _colour(shape.rgba)
    if shape.kind == "box":
        entity["cubes"].append({"pose": pose, "size": vector(shape.size), "color": colour})
    elif shape.kind == "sphere":
        entity["spheres"].append({"pose": pose, "size": vector(shape.size), "color": colour})
    elif shape.kind == "cylinder":
        entity["cylinders"].append({"pose": pose, "size": vector(shape.size),
                                    "bottom_scale": 1.0, "top_scale": 1.0, "color": colour})
    elif shape.kind == "mesh":
        path = resolve_mesh(shape.mesh, urdf_dir, package_dirs)
        if pace is not None:
            pace(_NEED_PER_MESH)
        embedded = _embedded(path)
        if embedded is not None:
            media_type, data = embedded
            # a converted STL has no colour of its own: the URDF's material is its colour
            entity["models"].append({"pose": pose, "scale": vector(shape.size),
                                     "color": colour,
                                     "override_color": path.suffix.lower() == ".stl",
                                     "url": "", "media_type": media_type, "data": data})
            return
        url = shape.mesh if "://" in shape.mesh and not shape.mesh.startswith(
            ("file://", "package://")) else path.resolve().as_uri()
        entity["models"].append({"pose": pose, "scale": vector(shape.size), "color": colour,
                                 "override_color": False, "url": url, "media_type": "",
                                 "data": ""})


def _target_entity(log_time: int) -> dict[str, Any]:
    """Axes (x red, y green, z blue) and a ball, locked to :data:`TARGET_FRAME`."""
    entity = _entity(log_time, TARGET_FRAME, "target")
    rotations = (np.eye(3), np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
                 np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]))
    colours = ((0.9, 0.1, 0.1, 1.0), (0.1, 0.8, 0.1, 1.0), (0.1, 0.3, 0.95, 1.0))
    for R, rgba in zip(rotations, colours, strict=True):  # an arrow points along its x
        T = np.eye(4)
        T[:3, :3] = R
        entity["arrows"].append({
            "pose": _pose(T), "shaft_length": 0.8 * _TARGET_AXIS_LENGTH,
            "shaft_diameter": 0.01, "head_length": 0.2 * _TARGET_AXIS_LENGTH,
            "head_diameter": 0.025, "color": _colour(rgba),
        })
    entity["spheres"].append({"pose": _pose(np.eye(4)), "size": vector((0.05,) * 3),
                              "color": _colour(_TARGET_RGBA)})
    return entity


def _scene(tree: RobotTree, keep: Callable[[LinkShape], bool], prefix: str,
           package_dirs: Sequence[str], pace: Callable[[float], object] | None = None
           ) -> dict[str, dict[str, Any]]:
    entities: dict[str, dict[str, Any]] = {}
    urdf_dir = tree.urdf_path.parent
    for shape in tree.shapes:
        if keep(shape):
            entity = entities.setdefault(shape.link, _entity(0, shape.link,
                                                             f"{prefix}/{shape.link}"))
            _add_shape(entity, shape, urdf_dir, package_dirs, pace)
    return entities


def shape_scene(tree: RobotTree) -> dict[str, Any]:
    """The ``foxglove.SceneUpdate`` of the URDF's boxes, cylinders and spheres and the
    target (stamped 0); the meshes are in :func:`mesh_scene`."""
    entities = _scene(tree, lambda s: s.kind != "mesh", "robot", ())
    return {"deletions": [], "entities": [*entities.values(), _target_entity(0)]}


def mesh_scene(tree: RobotTree, package_dirs: Sequence[str] = (),
               pace: Callable[[float], object] | None = None) -> dict[str, Any] | None:
    """The ``foxglove.SceneUpdate`` of the URDF's meshes, embedded (stamped 0); None if
    the URDF has none.

    Reads and converts every mesh file (once per process: cached): call it off the
    control thread (the recorder's writer thread does), with ``pace`` called before each
    mesh (:data:`~mmteleop.io.mcap_writer.Pace`).
    """
    if not any(s.kind == "mesh" for s in tree.shapes):
        return None
    entities = _scene(tree, lambda s: s.kind == "mesh", "mesh", package_dirs, pace)
    return {"deletions": [], "entities": list(entities.values())}


def restamp(scene: dict[str, Any], log_time: int) -> dict[str, Any]:
    """``scene`` with every entity stamped ``log_time`` (in place; returned)."""
    stamp = time_dict(log_time)
    for entity in scene["entities"]:
        entity["timestamp"] = stamp
    return scene
