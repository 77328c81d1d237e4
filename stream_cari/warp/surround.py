"""The frame around the face, moved with it: a liquify warp that falls to zero at its border.

Overlay mode draws the caricature over the face only; what lies around it
(jaw line, neck, ears, hair, background) stays the frame's own pixels. Where
the caricature makes the face wider or narrower, those pixels must move with
the face's outline, or the old outline shows behind a narrower face and a
wider one ends in a seam. So the frame around the face is drawn as a grid in
frame pixels whose vertices move by a smooth field: the face's own
displacement at its edge as the frame shows it (:class:`VisibleOutline`), zero
on the grid's border, a 2D thin-plate spline in between (Bookstein 1989,
kernel U(r) = r² log r: the smoothest field through those values). Each grid vertex is coloured from the frame at where
it was, so the surroundings are the frame itself, moved.

Coordinates are frame pixels, (x, row), float64. Pure numpy.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from stream_cari.model.geometry import outer_border_points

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
#: The face's edge is taken in this many equal angles about its centre, seen from the camera: in each,
#: the point farthest out. As many as the outline has anchors, so that a frontal face keeps about one
#: outline point in each.
EDGE_SECTORS = 32
#: A sector's farthest point is the edge only when it reaches this share of the way to the line between
#: the picks up to ``NEIGHBOUR_PICKS`` on either side of it (the face's edge is convex but for dents of a
#: few per cent at the jaw's corners).
EDGE_REACH_SHARE = 0.9
NEIGHBOUR_PICKS = 2


class VisibleOutline:
    """The face's edge as the frame shows it, where the surround's warp takes the face's displacement.

    On a turned head the far side's outline lies behind the cheek: it moves as the hidden side of the
    head does, not as the cheek's edge the frame shows, and the frame beside that edge, moved by it,
    was pulled out past the drawn face (the background's edge doubled beside obama's far cheek from
    strength 1). So the edge is taken as the frame shows it: the candidates are the outline's points
    that face the camera and the fitted face's silhouette within ``band_cm`` of the outline (the
    vertices of the edges between a triangle facing the camera and one facing away), and in each of
    ``EDGE_SECTORS`` equal angles about the outline's centre, seen from the camera, the one farthest
    out is the edge there. A silhouette inside the face (an eye socket's, the nose's) lies nearer the
    centre than the face's edge in its direction, and is not taken.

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
        self._band = triangles[np.all(distance[triangles] <= band_cm, axis=1)]
        # Each outline point's normal: the sum of its band triangles' area-weighted normals.
        corners = self._band.reshape(-1)
        point_of_row = np.full(rest.shape[0], -1, np.int64)
        point_of_row[self.outline_rows] = np.arange(self.outline_rows.size)
        touching = point_of_row[corners] >= 0
        self._outline_incidence = coo_matrix(
            (np.ones(np.count_nonzero(touching)), (point_of_row[corners[touching]],
                                                   np.repeat(np.arange(len(self._band)), 3)[touching])),
            shape=(self.outline_rows.size, len(self._band))).tocsr()
        # The band's inner edges, each with the two triangles on either side of it.
        edges = np.sort(np.concatenate([self._band[:, [0, 1]], self._band[:, [1, 2]], self._band[:, [2, 0]]]), axis=1)
        sides = np.tile(np.arange(len(self._band)), 3)
        order = np.lexsort((edges[:, 1], edges[:, 0]))
        edges, sides = edges[order], sides[order]
        shared = np.flatnonzero((edges[1:] == edges[:-1]).all(axis=1))
        self._inner_edges = edges[shared]
        self._edge_sides = np.column_stack([sides[shared], sides[shared + 1]])

    def rows(self, fitted: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """The mesh rows of the face's edge for the fitted face at ``rotation``.

        Parameters
        ----------
        fitted : ndarray, shape (R, 3)
            The fitted mesh, model cm.
        rotation : ndarray, shape (3, 3)
            Model to camera of the frame; its third row points towards the camera.

        Returns
        -------
        ndarray of int64, shape (≤ EDGE_SECTORS,)
            In order of angle about the outline's centre, one per sector that has a candidate: on a
            frontal face mostly the outline's own points, on a turned one the silhouette where the
            outline faces away. Empty when nothing faces the camera.
        """
        fitted = np.asarray(fitted, np.float64)
        rotation = np.asarray(rotation, np.float64)
        band = self._band
        first = fitted[band[:, 0]]
        towards = np.cross(fitted[band[:, 1]] - first, fitted[band[:, 2]] - first) @ rotation[2]
        facing = towards > 0.0
        turning = facing[self._edge_sides[:, 0]] != facing[self._edge_sides[:, 1]]
        candidates = np.union1d(self.outline_rows[(self._outline_incidence @ towards) > 0.0],
                                self._inner_edges[turning])
        if not candidates.size:
            return candidates
        centre = (fitted[self.outline_rows if self.outline_rows.size else candidates] @ rotation[:2].T).mean(axis=0)
        offset = fitted[candidates] @ rotation[:2].T - centre
        angle = np.arctan2(offset[:, 1], offset[:, 0])
        sector = np.minimum(((angle + np.pi) / (2.0 * np.pi) * EDGE_SECTORS).astype(np.int64), EDGE_SECTORS - 1)
        reach = np.hypot(offset[:, 0], offset[:, 1])
        order = np.lexsort((-reach, sector))
        _, farthest = np.unique(sector[order], return_index=True)
        picked, point = candidates[order[farthest]], offset[order[farthest]]
        if picked.size <= 2 * NEIGHBOUR_PICKS:
            return picked
        # A sector holds no edge point where its farthest lies well inside the line between the picks
        # on either side of it (the outline's points are spread by length, not by angle, so a sector
        # may have none, and its farthest is an eye socket's or a brow's silhouette).
        direction = point / np.maximum(np.hypot(point[:, 0], point[:, 1]), 1e-12)[:, None]
        edge_reach = np.zeros(picked.size)
        for step in range(1, NEIGHBOUR_PICKS + 1):
            before, after = np.roll(point, step, axis=0), np.roll(point, -step, axis=0)
            along = after - before
            crossing = direction[:, 0] * along[:, 1] - direction[:, 1] * along[:, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                reach_there = (before[:, 0] * along[:, 1] - before[:, 1] * along[:, 0]) / crossing
            edge_reach = np.maximum(edge_reach, np.where(np.isfinite(reach_there), reach_there, 0.0))
        return picked[np.hypot(point[:, 0], point[:, 1]) >= EDGE_REACH_SHARE * edge_reach]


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
