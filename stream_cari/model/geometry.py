"""Mesh geometry the renderer needs: vertex normals per frame, distances to a part's border, edges.

Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from stream_cari.model.face_model import FaceModel
from stream_cari.model.sparse import points_in_polygon


def mesh_edges(triangles: np.ndarray, vertex_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Each undirected edge of ``triangles`` once, and how many of them share it.

    Parameters
    ----------
    triangles : ndarray, shape (F, 3), int
    vertex_count : int
        More than the largest vertex id.

    Returns
    -------
    edges : ndarray, shape (E, 2), int64
        Smaller vertex id first, sorted by it and then by the other (as
        ``np.unique(..., axis=0)`` sorts rows).
    counts : ndarray, shape (E,), int64
        Triangles on each edge: 1 on an open border.
    """
    corners = np.asarray(triangles, np.int64)
    following = np.roll(corners, -1, axis=1)
    # One integer per edge: sorting integers is many times faster than np.unique over rows, and the
    # edges are found twice at each start-up.
    keys, counts = np.unique(np.minimum(corners, following) * vertex_count + np.maximum(corners, following),
                             return_counts=True)
    return np.column_stack(np.divmod(keys, vertex_count)), counts


class VertexNormals:
    """Area-weighted vertex normals for one topology.

    The triangle-to-vertex incidence is a sparse matrix built once, so a
    frame's normals are a cross product per triangle and one sparse product.

    Parameters
    ----------
    triangles : ndarray, shape (F, 3), int
        Counter-clockwise seen from outside.
    vertex_count : int
    """

    def __init__(self, triangles: np.ndarray, vertex_count: int) -> None:
        self.triangles = np.asarray(triangles, np.int64)
        self._corners = [np.ascontiguousarray(self.triangles[:, k]) for k in range(3)]
        rows = self.triangles.reshape(-1)
        columns = np.repeat(np.arange(self.triangles.shape[0]), 3)
        self._incidence = csr_matrix(coo_matrix((np.ones(rows.size, np.float32), (rows, columns)),
                                                shape=(vertex_count, self.triangles.shape[0])))

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        """Unit normals, shape (V, 3), float32; zero for vertices in no triangle."""
        return self.with_faces(vertices)[0]

    def with_faces(self, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit vertex normals (V, 3) and the triangles' area-weighted normals (F, 3), float32."""
        # Per coordinate: gathering 1-D columns is several times faster than (F, 3, 3) fancy indexing.
        x, y, z = np.asarray(vertices, np.float32).T.copy()
        first, second, third = self._corners
        ax, ay, az = x[second] - x[first], y[second] - y[first], z[second] - z[first]
        bx, by, bz = x[third] - x[first], y[third] - y[first], z[third] - z[first]
        # The cross product's length is twice the area: larger triangles weigh more.
        face_normals = np.column_stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])
        normals = self._incidence @ face_normals
        # Row lengths by einsum: np.linalg.norm(axis=1) on (V, 3) is three times slower.
        length = np.sqrt(np.einsum("ij,ij->i", normals, normals))
        normals /= np.maximum(length, 1e-12)[:, None]
        return normals, face_normals


#: A triangle counts as facing the camera down to this cosine: a little past the silhouette, so
#: triangles the caricature's vertex normals turn slightly stay drawn.
FACING_COSINE = -0.25


def triangle_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Each triangle's area-weighted normal (twice its area long), counter-clockwise seen from outside;
    (V, 3), (F, 3) int → (F, 3) float64."""
    # Per coordinate: gathering 1-D columns is several times faster than (F, 3, 3) fancy indexing.
    x, y, z = (np.ascontiguousarray(column) for column in np.asarray(vertices, np.float64).T)
    first, second, third = np.asarray(triangles).T
    ax, ay, az = x[second] - x[first], y[second] - y[first], z[second] - z[first]
    bx, by, bz = x[third] - x[first], y[third] - y[first], z[third] - z[first]
    return np.column_stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


def facing_camera(face_normals: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Which triangles can be seen from a camera with this rotation; (F, 3), (3, 3) → (F,) bool."""
    towards_camera = face_normals @ rotation[2].astype(np.float32)
    return towards_camera >= FACING_COSINE * np.sqrt(np.einsum("ij,ij->i", face_normals, face_normals))


def part_triangles(model: FaceModel, part: str) -> np.ndarray:
    """The triangles of one part of the model.

    Parameters
    ----------
    model : FaceModel
    part : str
        A key of ``model.part_ranges`` (``"face"``, ``"mouth_socket"``, ...).

    Returns
    -------
    ndarray, shape (F, 3), int
        The model's triangles whose three corners all lie in the part, vertex ids as in the model.
    """
    start, stop = model.part_ranges[part]
    return model.triangles[np.all((model.triangles >= start) & (model.triangles < stop), axis=1)]


def turned_over(triangles: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Which triangles a warp from ``before`` to ``after`` turned over: each one's normal after it
    points against, or square across, its normal before (the surface folded there).

    Parameters
    ----------
    triangles : ndarray, shape (F, 3), int
    before, after : ndarray, shape (V, 3)
        The same vertices before and after the warp, cm.

    Returns
    -------
    ndarray, shape (F,), bool
        True where the two normals' dot product is 0 or less: a triangle flattened onto a line
        counts, and so does one that had no area before.
    """
    return (triangle_normals(before, triangles) * triangle_normals(after, triangles)).sum(axis=1) <= 0.0


def border_distance(model: FaceModel, triangles: np.ndarray) -> np.ndarray:
    """Distance along the mesh (cm) from each vertex to the outer border of a triangle subset.

    Parameters
    ----------
    model : FaceModel
    triangles : ndarray, shape (F, 3), int
        The drawn subset. Its open edges (used by one triangle) form loops;
        the longest is the outer border — the others are holes such as the
        eyes and the mouth, which must not fade.

    Returns
    -------
    ndarray, shape (V,), float32
        0 on the border, growing inwards along the edges of the neutral mesh;
        ``inf`` for vertices the subset does not reach.
    """
    unique, counts = mesh_edges(triangles, model.vertex_count)
    lengths = np.linalg.norm(model.neutral[unique[:, 0]] - model.neutral[unique[:, 1]], axis=1)
    shape = (model.vertex_count,) * 2
    open_edges = counts == 1
    if not np.any(open_edges):
        return np.full(model.vertex_count, np.inf, np.float32)
    loops = coo_matrix((lengths[open_edges], tuple(unique[open_edges].T)), shape=shape).tocsr()
    _, loop_of = connected_components(loops, directed=False)
    border_vertices = np.unique(unique[open_edges])
    loop_length = np.bincount(loop_of[unique[open_edges, 0]], weights=lengths[open_edges])
    outer = border_vertices[loop_of[border_vertices] == np.argmax(loop_length)]
    graph = coo_matrix((lengths, tuple(unique.T)), shape=shape).tocsr()
    distance = dijkstra(graph, directed=False, indices=outer, min_only=True)
    return distance.astype(np.float32)


#: Overlay mode reaches this far (cm) past the face's outline seen from the front (the jaw contour
#: and the sides of the face), so that a jaw or cheek the caricature widens moves the frame's own
#: pixels there. Upwards it stops this far above the brows, below most hairlines: hair is the frame's.
OVERLAY_OUTSIDE_OUTLINE_CM = 1.0
OVERLAY_ABOVE_BROWS_CM = 3.5
#: Overlay mode leaves out the face part's vertices this far back (model z, cm; the jaw contour's
#: ends lie at 3.7): the ears and the sides of the head, which the person's picture does not match.
OVERLAY_MIN_DEPTH_CM = 2.5


def _outline_polygon(model: FaceModel) -> np.ndarray:
    """The face's outline seen from the front (model x, y; cm): the jaw contour (iBUG 0–16) pushed
    out by ``OVERLAY_OUTSIDE_OUTLINE_CM``, closed over the forehead ``OVERLAY_ABOVE_BROWS_CM`` above
    the brows; shape (19, 2)."""
    landmarks = model.neutral[model.landmark_vertex_ids].astype(np.float64)
    jaw = landmarks[:17, :2]
    centre = np.array([0.0, jaw[:, 1].max()])
    outward = jaw - centre
    jaw = jaw + OVERLAY_OUTSIDE_OUTLINE_CM * outward / np.linalg.norm(outward, axis=1, keepdims=True)
    top = float(landmarks[17:27, 1].max()) + OVERLAY_ABOVE_BROWS_CM
    return np.vstack([jaw, [[jaw[-1, 0], top], [jaw[0, 0], top]]])


def overlay_region(model: FaceModel, feather_cm: float) -> tuple[np.ndarray, np.ndarray]:
    """What overlay mode draws and how its border fades.

    The face inside its outline seen from the front (:func:`_outline_polygon`:
    the jaw contour a little widened, up to a little above the brows), the
    eyeballs and the mouth socket; not the ears, the sides and back of the
    head or the neck, which the frame around the face shows as they are
    (moved by the surround's warp, not drawn as the model's).

    Parameters
    ----------
    model : FaceModel
    feather_cm : float
        Width of the fade-in from the border, along the surface; 0 for a hard edge.

    Returns
    -------
    seam : ndarray, shape (V,), float32
        Opacity per vertex in [0, 1] (smoothstep of the distance to the border).
    triangles : ndarray, shape (F,), bool
        The triangles overlay mode draws.
    """
    start, stop = model.part_ranges["face"]
    neutral = model.neutral.astype(np.float64)
    kept = points_in_polygon(neutral[:, :2], _outline_polygon(model)) & (neutral[:, 2] > OVERLAY_MIN_DEPTH_CM)
    in_face = (model.triangles >= start) & (model.triangles < stop)
    face_triangles = np.all(in_face, axis=1) & np.all(kept[model.triangles], axis=1)
    neck_start, neck_stop = model.part_ranges["head_and_neck"]
    in_neck = np.any((model.triangles >= neck_start) & (model.triangles < neck_stop), axis=1)
    triangles = face_triangles | (~np.any(in_face, axis=1) & ~in_neck)
    distance = border_distance(model, model.triangles[face_triangles])
    seam = np.ones(model.vertex_count, np.float32)
    if feather_cm > 0.0:
        ramp = np.clip(distance[start:stop] / feather_cm, 0.0, 1.0)
        seam[start:stop] = ramp * ramp * (3.0 - 2.0 * ramp)
    return seam, triangles


def distance_along_surface(model: FaceModel, sources: np.ndarray, limit: float) -> np.ndarray:
    """Distance (cm) from the nearest of ``sources`` along the edges of the neutral mesh, for every vertex;
    ``inf`` past ``limit``. Shape (V,), float64."""
    edges, _ = mesh_edges(model.triangles, model.vertex_count)
    lengths = np.linalg.norm(model.neutral[edges[:, 0]] - model.neutral[edges[:, 1]], axis=1)
    graph = coo_matrix((lengths, tuple(edges.T)), shape=(model.vertex_count,) * 2).tocsr()
    return dijkstra(graph, directed=False, indices=sources, min_only=True, limit=limit)


#: The live (current-frame) texture fades out over this distance (cm) outside the inner face.
LIVE_FEATHER_CM = 1.5


def live_region(model: FaceModel, inner_vertices: np.ndarray) -> np.ndarray:
    """Per vertex, how much the current frame colours it: the inner face, eyes and mouth.

    Eyes, gaze, blinks, lips and teeth change every frame, so inside the
    landmark outline the renderer samples the frame itself (eq. 8) wherever it
    sees the surface well; the kept texture covers the rest. The weight is 1
    on the inner face and the eyeballs and mouth socket, and falls smoothly to
    0 over ``LIVE_FEATHER_CM`` outside the inner face.

    Parameters
    ----------
    model : FaceModel
    inner_vertices : ndarray of int
        The inner face (``stream_cari.model.sparse.face_region_vertices``).

    Returns
    -------
    ndarray, shape (V,), float32
    """
    inside = np.zeros(model.vertex_count, bool)
    inside[inner_vertices] = True
    for part in ("mouth_socket", "eyeball_left", "eyeball_right"):
        start, stop = model.part_ranges[part]
        inside[start:stop] = True
    distance = distance_along_surface(model, np.flatnonzero(inside), LIVE_FEATHER_CM)
    ramp = 1.0 - np.clip(distance / LIVE_FEATHER_CM, 0.0, 1.0)
    return (ramp * ramp * (3.0 - 2.0 * ramp)).astype(np.float32)


#: Overlay's test of what the frame hides is left out this close (cm, along the surface) to the eyes'
#: and the lips' landmarks, and fades in over as much again: where the fitted eyelids and lips stand a
#: little off the person's, the test would take the kept texture (lip colour, skin) for the frame's own
#: teeth, mouth and eyes, which the frame does show.
OCCLUSION_FREE_CM = 1.0


def occlusion_region(model: FaceModel) -> np.ndarray:
    """Per vertex, how much overlay's occlusion test applies: 1 on the face's skin, 0 on and around the
    eyes and the mouth (the eyeballs, the mouth socket, the lids and lips), smooth in between.

    Returns
    -------
    ndarray, shape (V,), float32
    """
    start, stop = model.part_ranges["face"]
    around = model.landmark_vertex_ids[36:68]
    distance = distance_along_surface(model, np.asarray(around), 2.0 * OCCLUSION_FREE_CM)
    ramp = np.clip(distance / OCCLUSION_FREE_CM - 1.0, 0.0, 1.0)
    weight = np.zeros(model.vertex_count, np.float32)
    weight[start:stop] = (ramp * ramp * (3.0 - 2.0 * ramp))[start:stop]
    return weight


def outer_border_points(triangles: np.ndarray, positions: np.ndarray, count: int) -> np.ndarray:
    """``count`` vertices spread evenly, by length, along the outer border of a triangle set.

    The border's open edges form loops; the longest is the outer one (the
    others are holes: eyes, mouth). Walked in order, its vertices are taken
    every ``length / count`` along it, so every part of the outline has one.

    Parameters
    ----------
    triangles : ndarray, shape (F, 3), int
    positions : ndarray, shape (V, 3)
        Vertex positions the lengths are measured on (the neutral head).
    count : int

    Returns
    -------
    ndarray of int64, shape (≤ count,)
        Vertex ids, in order along the loop; empty when there is no border.
    """
    edges, uses = mesh_edges(triangles, positions.shape[0])
    open_edges = edges[uses == 1]
    if not open_edges.size:
        return np.zeros(0, np.int64)
    lengths = np.linalg.norm(positions[open_edges[:, 0]] - positions[open_edges[:, 1]], axis=1)
    shape = (positions.shape[0],) * 2
    graph = coo_matrix((np.ones(len(open_edges)), tuple(open_edges.T)), shape=shape).tocsr()
    _, loop_of = connected_components(graph, directed=False)
    loop_length = np.bincount(loop_of[open_edges[:, 0]], weights=lengths)
    outer = np.argmax(loop_length)
    loop_edges = open_edges[loop_of[open_edges[:, 0]] == outer]
    neighbours: dict[int, list[int]] = {}
    for a, b in loop_edges:
        neighbours.setdefault(int(a), []).append(int(b))
        neighbours.setdefault(int(b), []).append(int(a))
    # Walk the loop (where the border touches itself, a vertex has more than two neighbours: the walk
    # takes the first it has not been to).
    order, seen = [int(loop_edges[0, 0])], {int(loop_edges[0, 0])}
    while True:
        following = [v for v in neighbours[order[-1]] if v not in seen]
        if not following:
            break
        order.append(following[0])
        seen.add(following[0])
    walk = np.array(order, np.int64)
    steps = np.linalg.norm(np.diff(positions[np.r_[walk, walk[:1]]], axis=0), axis=1)
    along = np.concatenate([[0.0], np.cumsum(steps)[:-1]])
    wanted = np.linspace(0.0, steps.sum(), count, endpoint=False)
    return walk[np.unique(np.searchsorted(along, wanted).clip(0, walk.size - 1))]
