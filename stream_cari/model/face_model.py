"""The ICT Face Model Light as arrays: OBJ parsing, part selection, triangulation.

Pure numpy. Finding the files and caching the result is :mod:`stream_cari.assets`.

Model space (ICT's): centimetres, +x towards the subject's left, +y up,
+z out of the face towards the viewer; right-handed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: ICT vertex ranges ``[first, last]`` (inclusive) of the parts we keep, from
#: ICT-FaceKit's README table "Face Model Topology". The face and head-and-neck
#: are the skin; the mouth socket and eyeballs are what rendering shows through
#: an open mouth and open eyes.
KEPT_PARTS: dict[str, tuple[int, int]] = {
    "face": (0, 9408),
    "head_and_neck": (9409, 11247),
    "mouth_socket": (11248, 13293),
    "eyeball_left": (21451, 23020),
    "eyeball_right": (23021, 24590),
}

#: Number of vertices in the full ICT topology.
ICT_VERTEX_COUNT = 26719


@dataclass(frozen=True)
class ObjMesh:
    """Geometry read from one Wavefront OBJ file.

    Attributes
    ----------
    vertices : ndarray, shape (V, 3), float64
    uvs : ndarray, shape (T, 2), float64
        Texture coordinates, (0, 0) at the bottom-left of the texture (OBJ's
        convention).
    polygons : list of ndarray
        Vertex ids (0-based) of each polygon, 3 or more each.
    polygon_uvs : list of ndarray
        Texture-coordinate ids of each polygon, parallel to ``polygons``.
    """

    vertices: np.ndarray
    uvs: np.ndarray
    polygons: list[np.ndarray]
    polygon_uvs: list[np.ndarray]


def parse_obj_vertices(text: str) -> np.ndarray:
    """Vertex positions of an OBJ file, shape (V, 3), float64.

    Faster than :func:`parse_obj` for the identity and expression files,
    which share the neutral mesh's topology and differ only in positions.
    """
    rows = [line[2:] for line in text.splitlines() if line.startswith("v ")]
    return np.array(" ".join(rows).split(), dtype=np.float64).reshape(-1, 3)


def parse_obj(text: str) -> ObjMesh:
    """Parse vertices, texture coordinates and polygons of an OBJ file.

    Only ``v``, ``vt`` and ``f`` records are read; face records must be of the
    ``v/vt`` or ``v/vt/vn`` form, as ICT's are.
    """
    vertex_rows, uv_rows, polygons, polygon_uvs = [], [], [], []
    for line in text.splitlines():
        if line.startswith("v "):
            vertex_rows.append(line[2:])
        elif line.startswith("vt "):
            uv_rows.append(line[3:])
        elif line.startswith("f "):
            corners = [corner.split("/") for corner in line[2:].split()]
            polygons.append(np.array([int(c[0]) - 1 for c in corners], dtype=np.int64))
            polygon_uvs.append(np.array([int(c[1]) - 1 for c in corners], dtype=np.int64))
    vertices = np.array(" ".join(vertex_rows).split(), dtype=np.float64).reshape(-1, 3)
    uvs = np.array(" ".join(uv_rows).split(), dtype=np.float64).reshape(-1, 2)
    return ObjMesh(vertices, uvs, polygons, polygon_uvs)


def triangulate(polygons: list[np.ndarray]) -> np.ndarray:
    """Fan-triangulate convex polygons; shape (F, 3), int64, same winding."""
    triangles = [
        (polygon[0], polygon[corner], polygon[corner + 1])
        for polygon in polygons
        for corner in range(1, len(polygon) - 1)
    ]
    return np.array(triangles, dtype=np.int64).reshape(-1, 3)


@dataclass(frozen=True)
class FaceModel:
    """The parts of the ICT Face Model Light that stream-cari uses.

    All positions are in ICT model space (centimetres, see module docstring).
    ``V`` is the number of kept vertices; kept vertex ``i`` is ICT vertex
    ``ict_vertex_ids[i]``. The face part comes first and keeps ICT's ids, so
    landmark vertex ids index ``neutral`` directly.

    Attributes
    ----------
    neutral : ndarray, shape (V, 3), float32
        The generic neutral head.
    identity_basis : ndarray, shape (100, V, 3), float32
        ``identityNNN - neutral``: one standard deviation of mode NNN.
    expression_basis : ndarray, shape (E, V, 3), float32
        ``expression - neutral`` at weight 1, in the order of ``expression_names``.
    expression_names : tuple of str
    triangles : ndarray, shape (F, 3), int32
        Kept-vertex ids, counter-clockwise seen from outside.
    triangle_uvs : ndarray, shape (F, 3), int32
        Ids into ``uvs`` for each triangle corner (UV seams split corners).
    uvs : ndarray, shape (T, 2), float32
        ICT's texture coordinates, (0, 0) at the texture's bottom-left.
    ict_vertex_ids : ndarray, shape (V,), int32
    part_ranges : dict of str to (int, int)
        ``[start, stop)`` of each kept part in the kept-vertex numbering.
    landmark_vertex_ids : ndarray, shape (68,), int32
        ICT's Multi-PIE/iBUG-68 landmark vertices (``vertex_indices.json``).
    """

    neutral: np.ndarray
    identity_basis: np.ndarray
    expression_basis: np.ndarray
    expression_names: tuple[str, ...]
    triangles: np.ndarray
    triangle_uvs: np.ndarray
    uvs: np.ndarray
    ict_vertex_ids: np.ndarray
    part_ranges: dict[str, tuple[int, int]]
    landmark_vertex_ids: np.ndarray

    @property
    def vertex_count(self) -> int:
        return int(self.neutral.shape[0])


def kept_vertex_ids() -> np.ndarray:
    """ICT ids of the kept vertices, in kept order; shape (V,), int64."""
    return np.concatenate([np.arange(first, last + 1) for first, last in KEPT_PARTS.values()])


def select_parts(neutral: ObjMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangles of the kept parts in the kept-vertex numbering.

    Parameters
    ----------
    neutral : ObjMesh
        The full ICT neutral mesh (26,719 vertices).

    Returns
    -------
    kept_ids : ndarray, shape (V,), int64
        ICT ids of kept vertices.
    triangles : ndarray, shape (F, 3), int64
        Kept-vertex ids.
    triangle_uvs : ndarray, shape (F, 3), int64
    """
    if neutral.vertices.shape[0] != ICT_VERTEX_COUNT:
        raise ValueError(
            f"neutral mesh must have {ICT_VERTEX_COUNT} vertices, got {neutral.vertices.shape[0]}"
        )
    kept_ids = kept_vertex_ids()
    new_id = np.full(ICT_VERTEX_COUNT, -1, dtype=np.int64)
    new_id[kept_ids] = np.arange(kept_ids.size)
    kept_polygons, kept_polygon_uvs = [], []
    for polygon, polygon_uv in zip(neutral.polygons, neutral.polygon_uvs):
        if np.all(new_id[polygon] >= 0):
            kept_polygons.append(new_id[polygon])
            kept_polygon_uvs.append(polygon_uv)
    return kept_ids, triangulate(kept_polygons), triangulate(kept_polygon_uvs)


def part_ranges() -> dict[str, tuple[int, int]]:
    """``[start, stop)`` of each kept part in the kept-vertex numbering."""
    ranges, start = {}, 0
    for name, (first, last) in KEPT_PARTS.items():
        ranges[name] = (start, start + last - first + 1)
        start += last - first + 1
    return ranges
