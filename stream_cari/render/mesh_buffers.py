"""The drawn mesh on the GPU: its vertex buffers, and one index buffer rewritten per draw.

The meshes a frame hands the renderer have one row per model vertex it
may draw (``mesh_rows``); the drawn triangulation (:class:`~stream_cari.
model.drawn_mesh.DrawnMesh`) splits vertices at texture seams, so a drawn
vertex reads its position from a row, and its atlas coordinate from its own.
"""

from __future__ import annotations

import moderngl
import numpy as np

from stream_cari.model.atlas import Atlas
from stream_cari.model.drawn_mesh import DrawnMesh


class MeshBuffers:
    """Positions, normals and atlas coordinates per drawn vertex, and the drawn triangles' indices.

    Parameters
    ----------
    ctx : moderngl.Context
    vertex_count : int
        The model's vertex count V.
    atlas : Atlas
    drawn : DrawnMesh
        The triangles to draw.
    mesh_rows : ndarray of int, shape (R,), optional
        The model vertex of each row of the meshes :meth:`upload` is given:
        sorted, including every drawn vertex. Default: every model vertex, in order.

    Attributes
    ----------
    rows : ndarray of int64, shape (R,)
        The model vertex of each mesh row.
    vertex_ids : ndarray of int, shape (D,)
        The model vertex of each drawn vertex: what per-model-vertex values are taken at.
    vertex_rows : ndarray of int, shape (D,)
        The mesh row of each drawn vertex.
    triangles : ndarray of int, shape (K, 3)
        The drawn triangles in mesh rows: what ``facing`` masks refer to.
    faces : ndarray of int32, shape (K, 3)
        The drawn triangles in drawn vertices, as the index buffer holds them.
    position, normal : moderngl.Buffer
        Per drawn vertex, 3 float32 each: model cm and unit normal, rewritten by :meth:`upload`.
    uv : moderngl.Buffer
        Per drawn vertex, 2 float32: its atlas coordinate (made once).
    indices : moderngl.Buffer
        The index buffer the mesh's vertex arrays draw from, rewritten by :meth:`select`.

    Raises
    ------
    ValueError
        When ``mesh_rows`` is not sorted or leaves out a drawn vertex.
    """

    def __init__(self, ctx: moderngl.Context, vertex_count: int, atlas: Atlas, drawn: DrawnMesh,
                 mesh_rows: np.ndarray | None = None) -> None:
        vertex_ids, uv_ids, faces = drawn.vertex_ids, drawn.uv_ids, drawn.faces
        rows = np.arange(vertex_count) if mesh_rows is None else np.asarray(mesh_rows, np.int64)
        row_of_vertex = np.minimum(np.searchsorted(rows, vertex_ids), rows.size - 1)
        if not np.array_equal(rows[row_of_vertex], vertex_ids):
            raise ValueError("mesh_rows must be sorted and include every drawn vertex")
        self.rows = rows
        self.vertex_ids = vertex_ids
        self.vertex_rows = row_of_vertex
        self.triangles = row_of_vertex[faces]
        count = vertex_ids.size
        self.position = ctx.buffer(reserve=count * 12, dynamic=True)
        self.normal = ctx.buffer(reserve=count * 12, dynamic=True)
        self.uv = ctx.buffer(atlas.uvs[uv_ids].astype("f4").tobytes())
        # One index buffer rewritten per draw with the triangles that draw needs (the mode's part of
        # the head, facing the camera): llvmpipe's cost is per triangle, and half face away.
        self.faces = faces.astype("i4")
        self.indices = ctx.buffer(reserve=self.faces.nbytes, dynamic=True)

    def upload(self, vertices: np.ndarray, normals: np.ndarray) -> None:
        """Write a mesh's positions and normals, shape (R, 3) each (model cm, unit), at the drawn vertices."""
        self.position.write(np.ascontiguousarray(vertices[self.vertex_rows], "f4"))
        self.normal.write(np.ascontiguousarray(normals[self.vertex_rows], "f4"))

    def select(self, *parts: np.ndarray | None) -> list[tuple[int, int]]:
        """Write the chosen triangles (per part a mask over :attr:`triangles`, None for all) into the
        index buffer, one part after the other; each part's first index and count of indices."""
        chosen = [self.faces if part is None else self.faces[part] for part in parts]
        self.indices.write(np.ascontiguousarray(np.concatenate(chosen)))
        ranges, first = [], 0
        for part in chosen:
            ranges.append((first, int(part.size)))
            first += part.size
        return ranges
