"""Fewer triangles for drawing: quadric-error half-edge collapses (Garland & Heckbert 1997).

A software rasteriser's cost is per triangle: ICT's face puts 20,000 of them in
a 250-pixel-wide face, 3 pixels each, and drawing and rasterising them is most
of a frame. This picks a coarser triangulation of the same surface whose
vertices are a subset of the original ones, so a frame's dense mesh (of all
vertices) draws through it unchanged.

Each step collapses the cheapest edge u → v: u disappears, its triangles take
v instead, and the two triangles on the edge go. The cost is the squared
distance of v from the planes of every triangle merged into u and v so far
(the quadrics, area-weighted). A collapse is skipped when it would

* remove a locked vertex (open borders, texture seams, and vertices where the
  caller's triangle labels change, so each part keeps its exact outline),
* break the surface (the link condition: u and v may share only the two
  vertices opposite their edge), or
* turn a triangle by more than ``max_turn_deg`` from where it started, or
  fold it over in texture space.

Every kept triangle descends from one input triangle (its corners relabelled),
whose per-triangle flags it inherits.

Pure numpy.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from stream_cari.model.geometry import mesh_edges

#: Triangles thinner than this (twice the area over the squared longest edge) are not made.
MIN_SHAPE = 1e-3


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _unit_normal(p0, p1, p2):
    """Unit normal and shape quality of a triangle, or (None, 0) when it is degenerate."""
    normal = _cross(_sub(p1, p0), _sub(p2, p0))
    length = math.sqrt(normal[0] ** 2 + normal[1] ** 2 + normal[2] ** 2)
    if length == 0.0:
        return None, 0.0
    longest = max(sum(c * c for c in _sub(p1, p0)), sum(c * c for c in _sub(p2, p1)),
                  sum(c * c for c in _sub(p0, p2)))
    return (normal[0] / length, normal[1] / length, normal[2] / length), length / longest


def _uv_area(a, b, c):
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def border_vertices(triangles: np.ndarray, vertex_count: int) -> np.ndarray:
    """Vertices on an open edge (used by one triangle only); shape (V,), bool."""
    edges, counts = mesh_edges(triangles, vertex_count)
    border = np.zeros(vertex_count, bool)
    border[edges[counts == 1].reshape(-1)] = True
    return border


def label_borders(triangles: np.ndarray, labels: np.ndarray, vertex_count: int) -> np.ndarray:
    """Vertices whose triangles carry more than one label; shape (V,), bool."""
    corners = triangles.reshape(-1)
    corner_labels = np.repeat(np.asarray(labels), 3)
    low = np.full(vertex_count, np.iinfo(np.int64).max)
    high = np.full(vertex_count, np.iinfo(np.int64).min)
    np.minimum.at(low, corners, corner_labels)
    np.maximum.at(high, corners, corner_labels)
    return high > low


def decimate(vertices: np.ndarray, triangles: np.ndarray, target_count: int, locked: np.ndarray | None = None,
             texture_coordinates: np.ndarray | None = None,
             max_turn_deg: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Collapse edges until ``target_count`` triangles remain (or no collapse is allowed).

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
        Positions (any unit); the shape that is preserved.
    triangles : ndarray, shape (F, 3), int
        A manifold triangulation, consistently oriented.
    target_count : int
        Triangles wanted, ≥ 1.
    locked : ndarray of bool, shape (V,), optional
        Vertices that must stay (with the open-border vertices, always locked).
    texture_coordinates : ndarray, shape (V, 2), optional
        Per-vertex texture coordinates: collapses that fold a triangle over in
        texture space are skipped.
    max_turn_deg : float
        Largest angle a triangle's normal may turn from the input's.

    Returns
    -------
    source : ndarray, shape (K,), int64
        The input triangle each kept triangle descends from, ascending.
    kept : ndarray, shape (K, 3), int64
        The kept triangles, in input vertex ids, same orientation.
    """
    vertices = np.asarray(vertices, np.float64)
    triangles = np.asarray(triangles, np.int64)
    vertex_count = vertices.shape[0]
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles must have shape (F, 3), got {triangles.shape}")
    if target_count < 1:
        raise ValueError(f"target_count must be >= 1, got {target_count}")
    if not 0.0 < max_turn_deg < 180.0:
        raise ValueError(f"max_turn_deg must be in (0, 180), got {max_turn_deg}")
    frozen = border_vertices(triangles, vertex_count)
    if locked is not None:
        if np.shape(locked) != (vertex_count,):
            raise ValueError(f"locked must have shape ({vertex_count},), got {np.shape(locked)}")
        frozen |= np.asarray(locked, bool)
    uvs = None
    if texture_coordinates is not None:
        if np.shape(texture_coordinates) != (vertex_count, 2):
            raise ValueError(f"texture_coordinates must have shape ({vertex_count}, 2), "
                             f"got {np.shape(texture_coordinates)}")
        uvs = [tuple(uv) for uv in np.asarray(texture_coordinates, np.float64).tolist()]

    # Plane quadrics K = area · [n d][n d]ᵀ summed per vertex.
    p0, p1, p2 = (vertices[triangles[:, k]] for k in range(3))
    doubled = np.cross(p1 - p0, p2 - p0)
    area = np.linalg.norm(doubled, axis=1)
    unit = doubled / np.maximum(area, 1e-300)[:, None]
    planes = np.hstack([unit, -np.einsum("ij,ij->i", unit, p0)[:, None]])
    quadrics = np.zeros((vertex_count, 4, 4))
    face_quadrics = 0.5 * area[:, None, None] * planes[:, :, None] * planes[:, None, :]
    for corner in range(3):
        np.add.at(quadrics, triangles[:, corner], face_quadrics)
    homogeneous = np.hstack([vertices, np.ones((vertex_count, 1))])

    positions = [tuple(p) for p in vertices.tolist()]
    faces = triangles.tolist()
    start_normals = [tuple(n) for n in unit.tolist()]
    start_uv_sign = None
    if uvs is not None:
        start_uv_sign = [math.copysign(1.0, _uv_area(uvs[a], uvs[b], uvs[c])) for a, b, c in faces]
    alive = [True] * len(faces)
    around: list[set[int]] = [set() for _ in range(vertex_count)]
    for face, (a, b, c) in enumerate(faces):
        around[a].add(face)
        around[b].add(face)
        around[c].add(face)
    removed = [False] * vertex_count
    version = [0] * vertex_count
    min_cosine = math.cos(math.radians(max_turn_deg))

    heap: list[tuple[float, int, int, int, int]] = []

    def push(sources: np.ndarray, targets: np.ndarray) -> None:
        keep = ~frozen[sources]
        sources, targets = sources[keep], targets[keep]
        if sources.size == 0:
            return
        point = homogeneous[targets]
        costs = np.einsum("ni,nij,nj->n", point, quadrics[sources] + quadrics[targets], point)
        for cost, u, v in zip(costs.tolist(), sources.tolist(), targets.tolist()):
            heapq.heappush(heap, (cost, u, v, version[u], version[v]))

    # Each edge both ways; the heap orders its entries whole, so the order they are pushed in is free.
    edges, _ = mesh_edges(triangles, vertex_count)
    push(np.concatenate([edges[:, 0], edges[:, 1]]), np.concatenate([edges[:, 1], edges[:, 0]]))

    def neighbours(vertex: int) -> set[int]:
        found = set()
        for face in around[vertex]:
            found.update(faces[face])
        found.discard(vertex)
        return found

    count = len(faces)
    while count > target_count and heap:
        _, u, v, u_version, v_version = heapq.heappop(heap)
        if removed[u] or removed[v] or version[u] != u_version or version[v] != v_version:
            continue
        shared = around[u] & around[v]
        if len(shared) != 2:
            continue
        opposite = {w for face in shared for w in faces[face]} - {u, v}
        if neighbours(u) & neighbours(v) != opposite:
            continue
        moved = around[u] - shared
        allowed = True
        for face in moved:
            corners = [v if w == u else w for w in faces[face]]
            normal, shape = _unit_normal(*(positions[w] for w in corners))
            if normal is None or shape < MIN_SHAPE:
                allowed = False
                break
            start = start_normals[face]
            if normal[0] * start[0] + normal[1] * start[1] + normal[2] * start[2] < min_cosine:
                allowed = False
                break
            if uvs is not None and _uv_area(*(uvs[w] for w in corners)) * start_uv_sign[face] <= 0.0:
                allowed = False
                break
        if not allowed:
            continue
        for face in shared:
            alive[face] = False
            for w in faces[face]:
                around[w].discard(face)
        for face in moved:
            faces[face] = [v if w == u else w for w in faces[face]]
            around[v].add(face)
        around[u].clear()
        removed[u] = True
        quadrics[v] += quadrics[u]
        version[v] += 1
        count -= 2
        ring = np.fromiter(neighbours(v), np.int64)
        push(ring, np.full(ring.size, v))
        push(np.full(ring.size, v), ring)

    source = np.flatnonzero(alive)
    return source, np.array([faces[face] for face in source], np.int64).reshape(-1, 3)
