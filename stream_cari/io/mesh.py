"""Writing a textured-ready face mesh: Wavefront OBJ (our own writer) or binary glTF (trimesh).

Both files are in metres (glTF's unit, and what Blender assumes for OBJ),
+y up, +z out of the face — ICT's model space scaled from centimetres. Texture
coordinates follow OBJ/glTF conventions as trimesh writes them. Files are
written under a temporary name and renamed into place.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import trimesh

from stream_cari.errors import OutputError
from stream_cari.io.sinks import write_file_atomic

MESH_SUFFIXES = (".obj", ".glb")
CM_TO_M = 0.01


def split_seams(triangles: np.ndarray, triangle_uvs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One vertex per distinct (position, texture coordinate) pair, as glTF needs.

    Parameters
    ----------
    triangles, triangle_uvs : ndarray, shape (F, 3), int
        Position ids and texture-coordinate ids of each corner.

    Returns
    -------
    vertex_ids : ndarray, shape (N,), int64
        Position id of each new vertex.
    uv_ids : ndarray, shape (N,), int64
        Texture-coordinate id of each new vertex.
    faces : ndarray, shape (F, 3), int64
        Triangles over the new vertices.
    """
    corners = np.stack([triangles.reshape(-1), triangle_uvs.reshape(-1)], axis=1).astype(np.int64)
    pairs, inverse = np.unique(corners, axis=0, return_inverse=True)
    return pairs[:, 0], pairs[:, 1], inverse.reshape(-1, 3)


def obj_text(vertices_m: np.ndarray, uvs: np.ndarray, triangles: np.ndarray, triangle_uvs: np.ndarray) -> str:
    """An OBJ file's text: ``v``, ``vt`` and ``f v/vt`` records (1-based)."""
    out = io.StringIO()
    out.write("# stream-cari face mesh; metres, +y up, +z out of the face\n")
    np.savetxt(out, vertices_m, fmt="v %.6f %.6f %.6f")
    np.savetxt(out, uvs, fmt="vt %.6f %.6f")
    corners = np.stack([triangles + 1, triangle_uvs + 1], axis=2).reshape(-1, 6)
    np.savetxt(out, corners, fmt="f %d/%d %d/%d %d/%d")
    return out.getvalue()


def check_mesh_path(path: Path | None) -> None:
    """Refuse an unknown mesh format before any work is done (``None`` passes)."""
    if path is not None and Path(path).suffix.lower() not in MESH_SUFFIXES:
        raise OutputError(f"mesh {path}: unknown format {Path(path).suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")


def write_mesh(path: Path, vertices_cm: np.ndarray, triangles: np.ndarray, triangle_uvs: np.ndarray,
               uvs: np.ndarray) -> None:
    """Write a mesh as ``.obj`` or ``.glb``, chosen by the suffix.

    Parameters
    ----------
    path : Path
    vertices_cm : ndarray, shape (V, 3)
        Model space, centimetres (written in metres).
    triangles, triangle_uvs : ndarray, shape (F, 3), int
    uvs : ndarray, shape (T, 2)
        Texture coordinates, (0, 0) at the bottom-left.

    Raises
    ------
    OutputError
        Unknown suffix, or a folder or write that fails
        (:func:`~stream_cari.io.sinks.write_file_atomic`).
    """
    path = Path(path)
    check_mesh_path(path)
    vertices_m = np.asarray(vertices_cm, np.float64) * CM_TO_M
    if path.suffix.lower() == ".obj":
        payload = obj_text(vertices_m, uvs, triangles, triangle_uvs).encode()
    else:
        vertex_ids, uv_ids, faces = split_seams(triangles, triangle_uvs)
        mesh = trimesh.Trimesh(vertices_m[vertex_ids], faces, process=False,
                               visual=trimesh.visual.TextureVisuals(uv=uvs[uv_ids]))
        payload = mesh.export(file_type="glb")
    write_file_atomic(path, payload)
