"""The sparse morphable model (SMM): the paper's section 2.1 on the ICT model.

A sparse face is the model restricted to a handful of vertices. Two vertex
sets matter:

* the **60 sparse vertices** — iBUG-68 without the inner lip (60–67), with
  ICT's jawline substitutes for the contour (they lie on the frontal
  silhouette of the jaw, where iBUG's contour points are marked). They are
  fixed: the GFM's sparse vertices are the mean sparse face S_a (eq. 7) and the
  thin-plate spline's anchors.
* the **contour candidates** — for each cheek contour point, the face vertices
  on the same horizontal line of the cheek. The silhouette moves over the
  surface as the head turns, so fitting picks, per pose, the candidate that
  sticks out furthest in the image (contour fitting as in eos).

Pure numpy. Model space: ICT's, centimetres, +x the subject's left, +y up,
+z towards the viewer.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from stream_cari.model.correspondence import MeshCorrespondence
from stream_cari.model.face_model import FaceModel

SPARSE_POINT_COUNT = 60
#: ICT's jawline substitutes for iBUG 0–7 and 9–16 (ICT-FaceKit README), as ICT
#: vertex ids; the chin (iBUG 8) keeps its landmark vertex.
RIGHT_JAWLINE = (1278, 1272, 12, 1834, 243, 781, 2199, 1447)
LEFT_JAWLINE = (3661, 4390, 3022, 2484, 4036, 2253, 3490, 3496)
#: Contour points whose vertex slides to the silhouette: iBUG 0–5 and 11–16.
#: Those around the chin (6–10) stay on their vertex: seen from the front or
#: the side the chin's outline passes through them.
SLIDING_CONTOUR = np.array([0, 1, 2, 3, 4, 5, 11, 12, 13, 14, 15, 16])
#: Half-height (cm) of the horizontal band of cheek vertices a contour point
#: may slide to, and how far (cm) they may lie behind it (not onto the ear).
CONTOUR_BAND_CM = 0.35
CONTOUR_DEPTH_BEHIND_CM = 1.0
#: Candidates stay in the outer part of the cheek (this fraction of the fixed
#: vertex's distance from the midline and beyond): at the yaws we fit (±45°)
#: the far silhouette is the cheek, and the nose must not capture it.
CONTOUR_INNER_FRACTION = 0.5
#: Candidates kept per contour point, evenly spread from back to front: the
#: ICT face is dense (a band holds up to ~150 vertices) and a few millimetres'
#: spacing is finer than landmark noise.
CONTOUR_CANDIDATES = 16
#: Organs of the sparse layout (indices into the 60 points), for the local
#: exaggeration of figure 6 and for tests.
ORGANS: dict[str, np.ndarray] = {
    "jaw": np.arange(0, 17),
    "brow_right": np.arange(17, 22),
    "brow_left": np.arange(22, 27),
    "nose": np.arange(27, 36),
    "eye_right": np.arange(36, 42),
    "eye_left": np.arange(42, 48),
    "mouth": np.arange(48, 60),
}


def sparse_vertex_ids(model: FaceModel) -> np.ndarray:
    """The 60 fixed sparse vertices in the kept-vertex numbering; shape (60,), int64.

    The face part keeps ICT's ids, so ICT ids index the kept vertices directly.
    """
    ids = model.landmark_vertex_ids[:SPARSE_POINT_COUNT].astype(np.int64).copy()
    ids[0:8] = RIGHT_JAWLINE
    ids[9:17] = LEFT_JAWLINE
    return ids


def contour_candidates(model: FaceModel, anchor_ids: np.ndarray) -> list[np.ndarray]:
    """Face vertices each sliding contour point may move to.

    Parameters
    ----------
    model : FaceModel
    anchor_ids : ndarray, shape (60,), int64
        The fixed sparse vertices (:func:`sparse_vertex_ids`).

    Returns
    -------
    list of ndarray
        One int64 array of kept-vertex ids per entry of ``SLIDING_CONTOUR``;
        each includes the fixed vertex itself.
    """
    start, stop = model.part_ranges["face"]
    face = model.neutral[start:stop].astype(np.float64)
    candidates = []
    for point in SLIDING_CONTOUR:
        anchor = model.neutral[anchor_ids[point]].astype(np.float64)
        side = np.sign(anchor[0])
        chosen = np.flatnonzero(
            (np.abs(face[:, 1] - anchor[1]) <= CONTOUR_BAND_CM)
            & (face[:, 0] * side >= CONTOUR_INNER_FRACTION * np.abs(anchor[0]))
            & (np.abs(face[:, 0]) <= np.abs(anchor[0]) + 0.2)
            & (face[:, 2] >= anchor[2] - CONTOUR_DEPTH_BEHIND_CM)
        ) + start
        by_depth = chosen[np.argsort(model.neutral[chosen, 2])]
        spread = by_depth[np.unique(np.linspace(0, by_depth.size - 1, CONTOUR_CANDIDATES).round().astype(int))]
        candidates.append(np.union1d(spread, [anchor_ids[point]]))
    return candidates


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even–odd rule: which 2D points lie inside a closed polygon; (m, 2), (k, 2) → (m,) bool."""
    inside = np.zeros(points.shape[0], bool)
    x, y = points[:, 0], points[:, 1]
    for (x0, y0), (x1, y1) in zip(polygon, np.roll(polygon, -1, axis=0)):
        crosses = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at_y = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < x_at_y)
    return inside


def face_region_vertices(model: FaceModel) -> np.ndarray:
    """The face region: face-part vertices inside the landmark outline seen from the front.

    The outline runs along the jaw contour (iBUG 0–16) and back over the
    brows (26–17); vertices behind the cheek (z < 0) are left out. This is the
    area the caricature takes from the frame, and where fit errors are measured.

    Returns
    -------
    ndarray, shape (n,), int64
        Kept-vertex ids.
    """
    anchors = model.neutral[sparse_vertex_ids(model)].astype(np.float64)
    outline = anchors[np.r_[ORGANS["jaw"], ORGANS["brow_left"][::-1], ORGANS["brow_right"][::-1]], :2]
    start, stop = model.part_ranges["face"]
    face = model.neutral[start:stop].astype(np.float64)
    return np.flatnonzero(points_in_polygon(face[:, :2], outline) & (face[:, 2] > 0.0)) + start


@dataclass(frozen=True)
class SparseModel:
    """The SMM: a linear model of sparse 3D faces.

    ``R`` rows are the model restricted to the 60 sparse vertices followed by
    every contour candidate and ICT's 68 landmark vertices, then the face-mesh
    network's 468 points as surface points (:mod:`stream_cari.model.correspondence`);
    ``sparse_rows``, ``candidate_rows``, ``landmark_rows`` and ``mesh_rows`` index them.

    Attributes
    ----------
    vertex_ids : ndarray, shape (R,), int64
        Kept-vertex ids of the rows; for a face-mesh point, the corner of its
        triangle with the largest barycentric weight.
    mean : ndarray, shape (R, 3), float64
        The GFM at those vertices, cm. ``mean[:60]`` is S_a (eq. 7).
    identity : ndarray, shape (100, R, 3), float64
        Identity modes, one standard deviation each (prior N(0, 1)).
    expression : ndarray, shape (E, R, 3), float64
        Expression blendshapes at weight 1.
    expression_names : tuple of str
    candidate_rows : list of ndarray
        For each point in ``SLIDING_CONTOUR``, its candidate rows.
    landmark_rows : ndarray, shape (68,), int64
        Rows of ICT's iBUG-68 landmark vertices (``FaceModel.landmark_vertex_ids``).
    mesh_rows : ndarray, shape (468,), int64
        Rows of the face-mesh network's points, in its order.
    mesh_weights : ndarray, shape (468,), float64
        Each face-mesh point's weight in the fit, 0 for those left out (``MeshCorrespondence.weights``).
    """

    vertex_ids: np.ndarray
    mean: np.ndarray
    identity: np.ndarray
    expression: np.ndarray
    expression_names: tuple[str, ...]
    candidate_rows: list[np.ndarray]
    landmark_rows: np.ndarray
    mesh_rows: np.ndarray
    mesh_weights: np.ndarray

    @property
    def sparse_rows(self) -> np.ndarray:
        return np.arange(SPARSE_POINT_COUNT)

    @property
    def identity_count(self) -> int:
        return int(self.identity.shape[0])

    @property
    def expression_count(self) -> int:
        return int(self.expression.shape[0])

    @staticmethod
    def from_face_model(model: FaceModel, mesh: MeshCorrespondence | None = None) -> "SparseModel":
        """The SMM of ``model``; ``mesh`` places the face-mesh points (default: the packaged correspondence)."""
        mesh = mesh or MeshCorrespondence.load()
        if mesh.triangle_vertices.max() >= model.vertex_count:
            raise ValueError(f"the face-mesh correspondence names vertex {mesh.triangle_vertices.max()}, "
                             f"but the model has {model.vertex_count}")
        anchors = sparse_vertex_ids(model)
        candidates = contour_candidates(model, anchors)
        landmarks = model.landmark_vertex_ids.astype(np.int64)
        extra = np.setdiff1d(np.concatenate([*candidates, landmarks]), anchors)
        vertex_ids = np.concatenate([anchors, extra])
        row_of = {int(v): r for r, v in enumerate(vertex_ids)}

        def with_mesh_points(values: np.ndarray) -> np.ndarray:
            """Rows at ``vertex_ids`` then at the mesh points, of an array whose second-last axis is vertices."""
            return np.concatenate([values[..., vertex_ids, :].astype(np.float64), mesh.points(values)], axis=-2)

        nearest_corner = mesh.triangle_vertices[np.arange(mesh.barycentric.shape[0]), mesh.barycentric.argmax(axis=1)]
        return SparseModel(
            vertex_ids=np.concatenate([vertex_ids, nearest_corner]),
            mean=with_mesh_points(model.neutral),
            identity=with_mesh_points(model.identity_basis),
            expression=with_mesh_points(model.expression_basis),
            expression_names=model.expression_names,
            candidate_rows=[np.array([row_of[int(v)] for v in c]) for c in candidates],
            landmark_rows=np.array([row_of[int(v)] for v in landmarks]),
            mesh_rows=vertex_ids.size + np.arange(mesh.barycentric.shape[0]),
            mesh_weights=mesh.weights.copy(),
        )

    def with_mesh_relief(self, offset_cm: np.ndarray) -> "SparseModel":
        """The model with each face-mesh point moved along the model's depth axis (z, towards the camera).

        Parameters
        ----------
        offset_cm : ndarray, shape (468,), float64
            Per face-mesh point, in the network's order, model cm
            (:attr:`~stream_cari.model.mesh_depth.MeshDepth.offset_cm`).

        Returns
        -------
        SparseModel
            The same rows, modes and blendshapes; only ``mean`` at ``mesh_rows`` differs.
        """
        offset_cm = np.asarray(offset_cm, np.float64)
        if offset_cm.shape != self.mesh_rows.shape or not np.isfinite(offset_cm).all():
            raise ValueError(f"offset_cm must be {self.mesh_rows.size} finite numbers, got shape {offset_cm.shape}")
        mean = self.mean.copy()
        mean[self.mesh_rows, 2] += offset_cm
        return replace(self, mean=mean)

    def sample_coefficients(self, count: int = 200, seed: int = 0) -> np.ndarray:
        """Identity coefficients of the paper's sample faces, drawn from N(0, 1) (ICT's sampler).

        Returns
        -------
        ndarray, shape (count, 100), float64
        """
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        return np.random.default_rng(seed).standard_normal((count, self.identity_count))

    def sample_faces(self, count: int = 200, seed: int = 0) -> np.ndarray:
        """The paper's raw SMM: ``count`` sample sparse faces, the columns of S (eq. 1).

        Each sample is the mean plus identity coefficients drawn from N(0, 1),
        the ICT sampler's distribution, over the 60 sparse points.

        Returns
        -------
        ndarray, shape (count, 60, 3), float64
            Sample sparse faces, cm.
        """
        coefficients = self.sample_coefficients(count, seed)
        sparse = self.identity[:, self.sparse_rows]
        return self.mean[self.sparse_rows] + np.tensordot(coefficients, sparse, axes=1)
