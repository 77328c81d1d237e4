"""The frame around the face, moved with it: a liquify warp that falls to zero at its border.

Overlay mode draws the caricature over the face only; what lies around it
(jaw line, neck, ears, hair, background) stays the frame's own pixels. Where
the caricature makes the face wider or narrower, those pixels must move with
the face's outline, or the old outline shows behind a narrower face and a
wider one ends in a seam. So the frame around the face is drawn as a grid in
frame pixels whose vertices move by a smooth field: the face's own
displacement at its edge as the frame shows it (:class:`VisibleOutline`), zero
on the grid's border, a 2D thin-plate spline in between (Bookstein 1989,
kernel U(r) = r² log r: the smoothest field through those values). Each grid
vertex is coloured from the frame at where it was, so the surroundings are the
frame itself, moved.

Coordinates are frame pixels, (x, row), float64. Pure numpy.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from stream_cari.model.geometry import outer_border_points, triangle_normals

#: The surround reaches this far beyond the face's box on each side, as a share of the box's size.
SURROUND_MARGIN = 0.5
#: Cells of the grid along each side: a vertex every 20–40 pixels for a face at 640×480, where the
#: field is smooth; llvmpipe pays for each triangle, so a finer grid costs drawing time for nothing.
GRID_CELLS = 12
#: Every how many of the grid's border vertices holds the spline at zero: 24 anchors for 12 cells.
RING_STEP = 2
#: The shares of the spline's move tried, in turn, until the grid folds nowhere (the last holds it still).
FOLD_FREE_SHARES = (1.0, 0.75, 0.5, 0.25, 0.0)
#: A displacement under this (pixels) at every anchor moves nothing worth drawing: the frame stays as it is.
STILL_PX = 0.05
#: Relative weight of smoothness against interpolation in the spline's solve (anchors of a turned head
#: can nearly coincide; an exact interpolant through them would swing).
SMOOTHING = 1e-4
#: How far inside the overlay's outline (cm, on the neutral head) the fitted face's silhouette is looked
#: for (:class:`VisibleOutline`): on obama's fits, turned by 27°, the far cheek's edge the frame shows
#: runs up to 5.7 cm inside the outline, which lies behind it.
SILHOUETTE_BAND_CM = 8.0
#: The silhouette's vertices are those whose normal's share towards the camera is within about this of 0
#: (a Gaussian weight of it).
SILHOUETTE_FRONTALITY = 0.07
#: An outline point turned away takes the silhouette within about this of it in the picture (cm seen from
#: the camera; a Gaussian weight of the distance): the cheek's edge in front of it, not a silhouette
#: elsewhere on the face.
SILHOUETTE_REACH_CM = 1.5
#: Of the silhouette near an outline point, the part farther from the outline's centre counts more, by
#: exp(this × its distance from the centre over the outline's mean distance): the face's edge, not an
#: eye socket's or a fold's silhouette inside it.
OUTWARD_PREFERENCE = 8.0
#: An outline point hands over to the silhouette as its normal's share towards the camera goes from the
#: first to the second (smoothly: an anchor that stepped between frames moved the frame round the face by
#: 5 px where the head stood still). Past 0: on a frontal face three of ICT's outline points at the jaw
#: face a little away (about −0.05), and the frame there moves with them as it did.
HAND_OVER_FRONTALITY = (-0.05, -0.25)
#: The summed silhouette weight at which the silhouette stands in for an outline point half way: where
#: little of it lies near, the outline point keeps its place.
SILHOUETTE_EVIDENCE = 0.5


class VisibleOutline:
    """The face's edge as the frame shows it, where the surround's warp takes the face's displacement.

    The outline's points are the anchors where they face the camera. On a turned head the far side's
    outline lies behind the cheek: it moves as the hidden side of the head does, not as the cheek's
    edge the frame shows, and the frame beside that edge, moved by it, was pulled out past the drawn
    face (the background's edge doubled beside obama's far cheek from strength 1). An outline point
    that faces away is replaced by the fitted face's silhouette near it in the picture (the vertices
    whose normal turns from the camera, within ``band_cm`` of the outline), the part farther out from
    the outline's centre counting more: the cheek's edge in front of it, not a silhouette inside the
    face. Everything is weighed smoothly (a Gaussian of the normal's turn and of the distance, the hand
    over as the outline point turns), so each anchor is a weighted mean of vertices that slides as the
    head turns: a first version, which took the farthest vertex in each of 32 angles, made the frame
    round the face step by 5 px between frames where the head stood still.

    Parameters
    ----------
    triangles : ndarray, shape (K, 3), int
        The triangles overlay mode draws, in mesh rows, counter-clockwise seen from outside.
    rest : ndarray, shape (R, 3)
        The neutral head at the same rows, model cm.
    outline_rows : ndarray of int, shape (n,)
        The outline's points (:func:`~stream_cari.model.geometry.outer_border_points`), mesh rows.
    band_cm : float
        How far inside the outline (straight-line distance on ``rest``) the silhouette is looked for, cm.
    """

    def __init__(self, triangles: np.ndarray, rest: np.ndarray, outline_rows: np.ndarray,
                 band_cm: float = SILHOUETTE_BAND_CM) -> None:
        triangles = np.asarray(triangles, np.int64)
        rest = np.asarray(rest, np.float64)
        self.outline_rows = np.asarray(outline_rows, np.int64)
        # Every vertex of the outer border (as many points as there are vertices takes each one).
        border = outer_border_points(triangles, rest, rest.shape[0])
        distance = cKDTree(rest[border]).query(rest)[0] if border.size else np.full(rest.shape[0], np.inf)
        band = triangles[np.all(distance[triangles] <= band_cm, axis=1)]
        # The band's own vertices, the outline's among them, and each vertex's triangles.
        self._rows, local = np.unique(np.concatenate([band.reshape(-1), self.outline_rows]), return_inverse=True)
        self._band = local[:band.size].reshape(band.shape)
        self._outline = local[band.size:]
        self._incidence = coo_matrix((np.ones(self._band.size), (self._band.reshape(-1),
                                                                  np.repeat(np.arange(len(band)), 3))),
                                     shape=(self._rows.size, len(band))).tocsr()

    def points(self, fitted: np.ndarray, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The face's edge for the fitted face at ``rotation``, one point for each outline point.

        Parameters
        ----------
        fitted : ndarray, shape (R, 3)
            The fitted mesh, model cm.
        rotation : ndarray, shape (3, 3)
            Model to camera of the frame; its third row points towards the camera.

        Returns
        -------
        rows : ndarray of int64, shape (m,)
            Mesh rows: the outline's points and the band's vertices that stand in for them.
        weights : ndarray of float64, shape (n, m)
            Each row sums to 1: the edge's point for each outline point is ``weights @ positions[rows]``,
            in the mesh and (the camera being scaled-orthographic) in the picture alike.
        """
        fitted = np.asarray(fitted, np.float64)
        rotation = np.asarray(rotation, np.float64)
        if not self._outline.size:
            return self._rows, np.zeros((0, self._rows.size))
        positions = fitted[self._rows]
        normals = self._incidence @ triangle_normals(positions, self._band)
        # Each vertex's normal's share towards the camera: the silhouette is where it is 0.
        towards = normals @ rotation[2] / np.maximum(np.linalg.norm(normals, axis=1), 1e-12)
        count = self._outline.size
        # How much the silhouette stands in for each outline point: none while it faces the camera, all
        # once it faces away (smoothly in between), where a silhouette lies near it.
        begins, ends = HAND_OVER_FRONTALITY
        turned = np.clip((towards[self._outline] - begins) / (ends - begins), 0.0, 1.0)
        turning = np.flatnonzero(turned > 0.0)
        # The vertices about the silhouette: past three of its widths the weight is under 1e-4.
        about = np.flatnonzero(np.abs(towards) < 3.0 * SILHOUETTE_FRONTALITY)
        if not turning.size or not about.size:
            return self._rows[self._outline], np.eye(count)
        weights = np.zeros((count, self._rows.size))
        weights[np.arange(count), self._outline] = 1.0
        seen_from = positions @ rotation[:2].T
        outline = seen_from[self._outline]
        centre = outline.mean(axis=0)
        reach = np.linalg.norm(seen_from[about] - centre, axis=1) / max(
            float(np.linalg.norm(outline - centre, axis=1).mean()), 1e-12)
        # Near each outline point, the vertices about the silhouette, the farther out the more.
        apart = ((outline[turning, None, :] - seen_from[None, about, :]) ** 2).sum(axis=2)
        silhouette = np.exp(-(towards[about] / SILHOUETTE_FRONTALITY) ** 2 - apart / (2.0 * SILHOUETTE_REACH_CM ** 2)
                            + OUTWARD_PREFERENCE * (reach - 1.0))
        found = silhouette.sum(axis=1)
        handed = turned[turning]
        handed = handed * handed * (3.0 - 2.0 * handed) * found / (found + SILHOUETTE_EVIDENCE)
        weights[turning[:, None], about[None, :]] += (handed / np.maximum(found, 1e-300))[:, None] * silhouette
        weights[turning, self._outline[turning]] -= handed
        used = np.flatnonzero(weights.any(axis=0))
        return self._rows[used], weights[:, used]


def surround_box(face_box: tuple[float, float, float, float], frame_size: tuple[int, int],
                 margin: float = SURROUND_MARGIN) -> tuple[int, int, int, int]:
    """The grid's box ``(x0, y0, x1, y1)``: the face's pixel box grown by ``margin`` of its size on each
    side, clipped to the frame of ``frame_size`` = (width, height)."""
    x0, y0, x1, y1 = face_box
    grow_x, grow_y = margin * (x1 - x0), margin * (y1 - y0)
    width, height = frame_size
    return (max(int(np.floor(x0 - grow_x)), 0), max(int(np.floor(y0 - grow_y)), 0),
            min(int(np.ceil(x1 + grow_x)), width), min(int(np.ceil(y1 + grow_y)), height))


def grid_triangles(cells: int = GRID_CELLS) -> np.ndarray:
    """The triangles of a ``cells`` × ``cells`` grid of :func:`grid_points`' vertices; (2 cells², 3) int32."""
    side = cells + 1
    corner = (np.arange(cells)[:, None] * side + np.arange(cells)[None, :]).reshape(-1)
    return np.concatenate([np.column_stack([corner, corner + 1, corner + side]),
                           np.column_stack([corner + 1, corner + side + 1, corner + side])]).astype(np.int32)


def grid_points(box: tuple[int, int, int, int], cells: int = GRID_CELLS) -> np.ndarray:
    """The grid's vertices over ``box``, row by row; ((cells + 1)², 2) float64 pixels."""
    x0, y0, x1, y1 = box
    xs, ys = np.linspace(x0, x1, cells + 1), np.linspace(y0, y1, cells + 1)
    return np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)


def grid_border(cells: int = GRID_CELLS) -> np.ndarray:
    """Which of :func:`grid_points`' vertices lie on the grid's border; ((cells + 1)²,) bool."""
    side = cells + 1
    row, column = np.divmod(np.arange(side * side), side)
    return (row == 0) | (row == cells) | (column == 0) | (column == cells)


def _kernel(points: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """U(r) = r² log r = ½ r² log r² between each point and each anchor, U(0) = 0; (m, 2), (n, 2) → (m, n).

    From the squared distances as one matrix product, an order of magnitude faster than the norm of
    every difference (an m × n × 2 array).
    """
    squared = (points * points).sum(axis=1)[:, None] + (anchors * anchors).sum(axis=1)[None] - 2.0 * points @ anchors.T
    squared = np.maximum(squared, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        values = 0.5 * squared * np.log(squared)
    values[squared <= 0.0] = 0.0
    return values


def thin_plate_2d(anchors: np.ndarray, values: np.ndarray, points: np.ndarray,
                  smoothing: float = SMOOTHING) -> np.ndarray:
    """The 2D thin-plate spline through ``values`` at ``anchors``, evaluated at ``points``.

    Parameters
    ----------
    anchors : ndarray, shape (n, 2)
    values : ndarray, shape (n, k)
        What the spline takes at each anchor (here a displacement, k = 2).
    points : ndarray, shape (m, 2)
    smoothing : float
        λ of the regularised solve [K + λI, P; Pᵀ, 0], in units of the
        anchors' spread (0: exact interpolation).

    Returns
    -------
    ndarray, shape (m, k), float64
    """
    anchors, points = np.asarray(anchors, np.float64), np.asarray(points, np.float64)
    # In units of the anchors' spread, so that the smoothing means the same at any frame size.
    origin, scale = anchors.mean(axis=0), max(float(np.ptp(anchors, axis=0).max()), 1e-9)
    a, p = (anchors - origin) / scale, (points - origin) / scale
    count = a.shape[0]
    affine = np.column_stack([np.ones(count), a])
    system = np.zeros((count + 3, count + 3))
    system[:count, :count] = _kernel(a, a) + smoothing * np.eye(count)
    system[:count, count:] = affine
    system[count:, :count] = affine.T
    right = np.zeros((count + 3, values.shape[1]))
    right[:count] = values
    weights = np.linalg.solve(system, right)
    return _kernel(p, a) @ weights[:count] + np.column_stack([np.ones(len(p)), p]) @ weights[count:]


def surround_positions(box: tuple[int, int, int, int], anchors: np.ndarray, displacements: np.ndarray,
                       cells: int = GRID_CELLS) -> np.ndarray | None:
    """Where the surround grid's vertices move: the face's displacement at its outline, zero at the border.

    Parameters
    ----------
    box : (int, int, int, int)
        The grid's box (:func:`surround_box`).
    anchors : ndarray, shape (n, 2)
        Points of the face's outline in the frame, where the fitted face is.
    displacements : ndarray, shape (n, 2)
        How far the caricature moves each of them, pixels.
    cells : int

    Returns
    -------
    ndarray, shape ((cells + 1)², 2), float64, or None
        The moved grid vertices, row by row (the grid's border where it
        was); None when no anchor moves by :data:`STILL_PX` or more, or the
        box is empty: the frame is then drawn as it is.
    """
    x0, y0, x1, y1 = box
    if x1 <= x0 or y1 <= y0 or not np.any(np.abs(displacements) >= STILL_PX):
        return None
    points = grid_points(box, cells)
    border = grid_border(cells)
    # Every few of the border's vertices are anchors too, held where they are (and the border itself
    # is not moved): the warp ends there without a seam. Each anchor adds to a solve of all of them.
    ring = points[border][::RING_STEP]
    spline_anchors = np.vstack([anchors, ring])
    values = np.vstack([displacements, np.zeros((len(ring), 2))])
    shift = thin_plate_2d(spline_anchors, values, points[~border])
    triangles = grid_triangles(cells)
    # A caricature far past any strength a face takes can pull the grid over itself, which would tear
    # the picture: the move is then shortened, as a whole, until no cell folds.
    for share in FOLD_FREE_SHARES:
        moved = points.copy()
        moved[~border] += share * shift
        if (_signed_areas(moved, triangles) > 0.0).all():
            break
    return moved


def _signed_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Twice each triangle's area, signed as the grid's own winding: ≤ 0 where a cell has folded over."""
    a, b, c = points[triangles[:, 0]], points[triangles[:, 1]], points[triangles[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
