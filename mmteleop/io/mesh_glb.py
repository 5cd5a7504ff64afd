"""A URDF's STL mesh as a small glTF binary (GLB), for Foxglove's model primitives.

Why glTF and not the STL bytes themselves: glTF is defined Y-up and Foxglove turns
every glTF model to its Z-up world, whereas it turns an STL by the panel's *mesh up
axis* setting (Y-up by default: a URDF's Z-up STL would lie on its side). And an
indexed mesh is about a quarter of the STL's size: STL stores each triangle's normal and
its three corners (50 bytes); the GLB stores each distinct corner once (12 bytes, about
half as many corners as triangles) and three indices per triangle (6 or 12 bytes), no
normals (glTF viewers then shade flat, which is what an STL's face normals give).

:func:`read_stl` reads binary and ASCII STL; :func:`glb_from_triangles` writes the
GLB (one mesh, one primitive, positions and indices; coordinates rotated from the
mesh's Z-up to glTF's Y-up: ``(x, y, z) -> (x, z, -y)``). Numpy only.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

__all__ = ["GLB_MEDIA_TYPE", "glb_from_stl", "glb_from_triangles", "read_stl"]

GLB_MEDIA_TYPE = "model/gltf-binary"
"""The media type of a GLB (``foxglove.ModelPrimitive.media_type``)."""
_GLB_MAGIC = 0x46546C67  # "glTF"
_JSON_CHUNK = 0x4E4F534A  # "JSON"
_BIN_CHUNK = 0x004E4942  # "BIN\0"
_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TRIANGLES = 4


def read_stl(data: bytes) -> np.ndarray:
    """The triangles of an STL file (binary or ASCII), shape (n, 3, 3), float32.

    Raises:
        ValueError: not an STL file.
    """
    if len(data) >= 84:
        (n,) = struct.unpack_from("<I", data, 80)
        if len(data) == 84 + 50 * n:  # binary: the size is exact
            records = np.frombuffer(data, dtype=np.uint8, count=50 * n, offset=84)
            floats = records.reshape(n, 50)[:, 12:48].copy().view("<f4")
            return floats.reshape(n, 3, 3).astype(np.float32)
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise ValueError("not an STL file")
    numbers = [line.split()[1:4] for line in text.splitlines()
               if line.strip().lower().startswith("vertex")]
    try:
        corners = np.array(numbers, dtype=np.float32)
    except ValueError:
        raise ValueError("not an STL file: a vertex without three numbers") from None
    if corners.size == 0 or len(corners) % 3:
        raise ValueError("not an STL file: no whole triangles")
    return corners.reshape(-1, 3, 3)


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def glb_from_triangles(triangles: np.ndarray) -> bytes:
    """A GLB of ``triangles`` (n, 3, 3) given Z-up; corners shared between triangles
    (equal coordinates) are stored once.

    Raises:
        ValueError: no triangle, or a coordinate that is not finite.
    """
    corners = np.asarray(triangles, dtype=np.float32).reshape(-1, 3)
    if corners.size == 0 or not np.isfinite(corners).all():
        raise ValueError("a mesh needs at least one triangle of finite coordinates")
    vertices, indices = np.unique(corners, axis=0, return_inverse=True)
    vertices = np.ascontiguousarray(
        np.stack([vertices[:, 0], vertices[:, 2], -vertices[:, 1]], axis=1), dtype="<f4")
    index_type = "<u2" if len(vertices) < 65536 else "<u4"
    index_bytes = np.asarray(indices, dtype=index_type).reshape(-1).tobytes()
    position_bytes = vertices.tobytes()
    binary = _pad(position_bytes + index_bytes, b"\0")
    gltf = {
        "asset": {"version": "2.0", "generator": "mmteleop"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1,
                                    "mode": _TRIANGLES}]}],
        "accessors": [
            {"bufferView": 0, "componentType": _FLOAT, "count": len(vertices),
             "type": "VEC3", "min": vertices.min(axis=0).tolist(),
             "max": vertices.max(axis=0).tolist()},
            {"bufferView": 1, "componentType": _USHORT if index_type == "<u2" else _UINT,
             "count": len(corners), "type": "SCALAR"},
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": len(position_bytes),
             "target": _ARRAY_BUFFER},
            {"buffer": 0, "byteOffset": len(position_bytes), "byteLength": len(index_bytes),
             "target": _ELEMENT_ARRAY_BUFFER},
        ],
        "buffers": [{"byteLength": len(binary)}],
    }
    text = _pad(json.dumps(gltf, separators=(",", ":")).encode(), b" ")
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join([struct.pack("<III", _GLB_MAGIC, 2, total),
                     struct.pack("<II", len(text), _JSON_CHUNK), text,
                     struct.pack("<II", len(binary), _BIN_CHUNK), binary])


def glb_from_stl(path: str | Path) -> bytes:
    """The GLB of the STL file at ``path`` (:func:`glb_from_triangles`).

    Raises:
        OSError: the file cannot be read.
        ValueError: it is not an STL file.
    """
    return glb_from_triangles(read_stl(Path(path).read_bytes()))
