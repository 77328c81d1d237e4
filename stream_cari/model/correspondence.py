"""Where each of the face-mesh network's 468 points lies on the ICT face.

The face-mesh network places the 468 vertices of MediaPipe's canonical face
mesh on a face. Each is a fixed point of the face surface (the mouth corner,
a spot on the cheek), not a silhouette point that slides over the surface as
the head turns, so each has one place on the ICT surface: the fit can take
all 468 as model points, with no iBUG-68 mapping in between (whose jaw is
11–15 % of the eye distance off, ``../shared/README.md``).

The correspondence is built once from the two neutral meshes: the canonical
mesh is brought onto ICT's mean face by the similarity that best aligns their
inner iBUG-51 landmarks (the canonical mesh's through the published mesh-to-
iBUG correspondence), then bent by the thin-plate spline through those 51
pairs, and each of its vertices is taken to the nearest point of ICT's face
and head surface, kept as a triangle and barycentric weights. It ships as
package data (``stream_cari/data/ict_from_mesh468.json``, written by
``benchmarks/fit_mesh_correspondence.py``), with the points the fit uses.

Pure numpy/scipy. Model space: ICT's, centimetres.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree

from stream_cari.model.face_model import FaceModel

MESH_POINT_COUNT = 468
#: A fit needs this many points at the least (``stream_cari.fitting.morphable.MIN_LANDMARKS``).
MIN_FITTED_POINTS = 8
#: Weights further apart than this leave the fit's normal equations ill-conditioned.
MAX_WEIGHT_RATIO = 1e3
CORRESPONDENCE_RESOURCE = "ict_from_mesh468.json"
#: Nearest triangles (by centroid) searched exactly for each point's closest surface point.
TRIANGLE_CANDIDATES = 48
#: Smoothing of the bending spline (cm²): the two meshes' landmarks are not
#: the same face, so the spline follows them loosely.
BENDING_SMOOTHING = 1.0


@dataclass(frozen=True)
class MeshCorrespondence:
    """Each face-mesh point as a point of the ICT surface.

    Attributes
    ----------
    triangle_vertices : ndarray, shape (468, 3), int64
        Kept-vertex ids of the ICT triangle each point lies on.
    barycentric : ndarray, shape (468, 3), float64
        Its weights on those vertices (non-negative, rows sum to 1).
    weights : ndarray, shape (468,), float64
        How much each point counts in the fit; 0 leaves it out. The packaged
        correspondence keeps half the points, spread evenly over the face,
        with every eyelid and lip point among them.
    distance_cm : ndarray, shape (468,), float64
        How far the bent canonical vertex was from the surface point (a
        check on the correspondence, not used by the fit).
    """

    triangle_vertices: np.ndarray
    barycentric: np.ndarray
    weights: np.ndarray
    distance_cm: np.ndarray

    def __post_init__(self) -> None:
        for name, shape in (("triangle_vertices", (MESH_POINT_COUNT, 3)), ("barycentric", (MESH_POINT_COUNT, 3)),
                            ("weights", (MESH_POINT_COUNT,)), ("distance_cm", (MESH_POINT_COUNT,))):
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {getattr(self, name).shape}")
        if (self.triangle_vertices < 0).any():
            raise ValueError("triangle_vertices must be vertex ids (>= 0)")
        if (self.barycentric < -1e-9).any() or not np.allclose(self.barycentric.sum(axis=1), 1.0, atol=1e-6):
            raise ValueError("barycentric rows must be non-negative and sum to 1")
        if not np.isfinite(self.weights).all() or (self.weights < 0).any():
            raise ValueError("weights must be finite and non-negative")
        if np.count_nonzero(self.weights) < MIN_FITTED_POINTS:
            raise ValueError(f"weights must keep at least {MIN_FITTED_POINTS} points, got {np.count_nonzero(self.weights)}")
        if self.weights.max() > MAX_WEIGHT_RATIO * self.weights[self.weights > 0].min():
            raise ValueError(f"weights must lie within a factor {MAX_WEIGHT_RATIO:g} of each other")

    def points(self, values: np.ndarray) -> np.ndarray:
        """Per-vertex values at the 468 surface points: (..., V, D) → (..., 468, D), float64.

        A mesh with ICT's kept vertices gives the points' positions; a mode's displacements, theirs.
        """
        corners = np.asarray(values, np.float64)[..., self.triangle_vertices, :]
        return np.einsum("pk,...pkd->...pd", self.barycentric, corners)

    def to_json(self) -> dict:
        return {"triangle_vertices": self.triangle_vertices.tolist(),
                "barycentric": np.round(self.barycentric, 6).tolist(),
                "weights": np.round(self.weights, 4).tolist(),
                "distance_cm": np.round(self.distance_cm, 4).tolist()}

    @staticmethod
    def from_json(data: dict) -> "MeshCorrespondence":
        barycentric = np.array(data["barycentric"], np.float64)
        # Stored to 6 decimals: renormalised, but a row that was not whole stays an error.
        if not np.allclose(barycentric.sum(axis=1), 1.0, atol=1e-5):
            raise ValueError("barycentric rows must sum to 1")
        return MeshCorrespondence(np.array(data["triangle_vertices"], np.int64),
                                  barycentric / barycentric.sum(axis=1, keepdims=True),
                                  np.array(data["weights"], np.float64), np.array(data["distance_cm"], np.float64))

    @staticmethod
    def load() -> "MeshCorrespondence":
        """The packaged correspondence."""
        text = resources.files("stream_cari.data").joinpath(CORRESPONDENCE_RESOURCE).read_text()
        return MeshCorrespondence.from_json(json.loads(text))


def similarity_transform(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The least-squares similarity taking ``source`` onto ``target`` (Umeyama): scale, rotation, translation.

    Parameters
    ----------
    source, target : ndarray, shape (n, d)
        Corresponding points, d = 2 or 3.

    Returns
    -------
    scale : float
    rotation : ndarray, shape (d, d)
    translation : ndarray, shape (d,)
        ``target ≈ scale · source @ rotation.T + translation``.
    """
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    centred_source, centred_target = source - source_mean, target - target_mean
    u, singular, vt = np.linalg.svd(centred_target.T @ centred_source)
    reflection = np.diag([1.0] * (source.shape[1] - 1) + [np.sign(np.linalg.det(u @ vt))])
    rotation = u @ reflection @ vt
    scale = float((singular * reflection.diagonal()).sum() / (centred_source ** 2).sum())
    return scale, rotation, target_mean - scale * rotation @ source_mean


def closest_surface_points(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray,
                           candidates: int = TRIANGLE_CANDIDATES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point's nearest point on a triangle mesh, among the triangles whose centroids are nearest.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
    vertices : ndarray, shape (V, 3)
    triangles : ndarray, shape (F, 3), int
    candidates : int
        Triangles examined per point (nearest centroids first).

    Returns
    -------
    triangle : ndarray, shape (n,), int64
        Index into ``triangles``.
    barycentric : ndarray, shape (n, 3), float64
    distance : ndarray, shape (n,), float64
    """
    corners = vertices[triangles]
    _, nearest = cKDTree(corners.mean(axis=1)).query(points, k=min(candidates, len(triangles)))
    nearest = nearest.reshape(len(points), -1)
    a, b, c = (corners[nearest, k] for k in range(3))
    query = points[:, None, :]
    # The closest point of the triangle's plane, if inside; otherwise of its nearest edge.
    edge_ab, edge_ac, offset = b - a, c - a, query - a
    d00, d01, d11 = (edge_ab * edge_ab).sum(-1), (edge_ab * edge_ac).sum(-1), (edge_ac * edge_ac).sum(-1)
    d20, d21 = (offset * edge_ab).sum(-1), (offset * edge_ac).sum(-1)
    determinant = np.maximum(d00 * d11 - d01 * d01, 1e-18)
    v = (d11 * d20 - d01 * d21) / determinant
    w = (d00 * d21 - d01 * d20) / determinant
    options = [np.stack([1.0 - v - w, v, w], axis=-1)]
    inside = (v >= 0) & (w >= 0) & (v + w <= 1)
    for start, end, first, second in ((a, b, 0, 1), (a, c, 0, 2), (b, c, 1, 2)):
        along = end - start
        t = np.clip(((query - start) * along).sum(-1) / np.maximum((along * along).sum(-1), 1e-18), 0.0, 1.0)
        weights = np.zeros(t.shape + (3,))
        weights[..., first], weights[..., second] = 1.0 - t, t
        options.append(weights)
    options = np.stack(options)
    located = np.einsum("onck,nckd->oncd", options, np.stack([a, b, c], axis=2))
    distances = np.linalg.norm(located - query[None], axis=-1)
    distances[0] = np.where(inside, distances[0], np.inf)
    option = np.argmin(distances, axis=0)
    rows = np.arange(len(points))[:, None]
    columns = np.arange(nearest.shape[1])[None, :]
    chosen_distance = distances[option, rows, columns]
    best = np.argmin(chosen_distance, axis=1)
    picked = option[np.arange(len(points)), best]
    return (nearest[np.arange(len(points)), best],
            options[picked, np.arange(len(points)), best], chosen_distance[np.arange(len(points)), best])


def build_mesh_correspondence(model: FaceModel, canonical: np.ndarray, ibug_from_mesh: list[list[int]],
                              inner: np.ndarray) -> MeshCorrespondence:
    """Place the canonical face mesh's vertices on ICT's mean face (see the module docstring).

    Parameters
    ----------
    model : FaceModel
    canonical : ndarray, shape (468, 3)
        MediaPipe's canonical face mesh vertices (any length unit).
    ibug_from_mesh : list of list of int
        For each iBUG-68 point, the mesh vertices whose mean it is.
    inner : ndarray, shape (k,), int
        The iBUG points to align by (the inner 51: the jaw is a silhouette, not a surface point).

    Returns
    -------
    MeshCorrespondence
        With every point's weight 1.
    """
    canonical = np.asarray(canonical, np.float64)
    if canonical.shape != (MESH_POINT_COUNT, 3):
        raise ValueError(f"canonical must have shape ({MESH_POINT_COUNT}, 3), got {canonical.shape}")
    if len(ibug_from_mesh) != len(model.landmark_vertex_ids):
        raise ValueError(f"ibug_from_mesh must list {len(model.landmark_vertex_ids)} points, got {len(ibug_from_mesh)}")
    mean_face = model.neutral.astype(np.float64)
    canonical_ibug = np.array([canonical[ids].mean(axis=0) for ids in ibug_from_mesh])[inner]
    ict_ibug = mean_face[model.landmark_vertex_ids][inner]
    scale, rotation, translation = similarity_transform(canonical_ibug, ict_ibug)
    aligned = scale * canonical @ rotation.T + translation
    aligned_ibug = scale * canonical_ibug @ rotation.T + translation
    bend = RBFInterpolator(aligned_ibug, ict_ibug - aligned_ibug, kernel="thin_plate_spline",
                           smoothing=BENDING_SMOOTHING)
    bent = aligned + bend(aligned)
    # The face and the head around it: the canonical mesh reaches under the chin, past the face part.
    surface_end = model.part_ranges["head_and_neck"][1]
    triangles = model.triangles[(model.triangles < surface_end).all(axis=1)].astype(np.int64)
    triangle, barycentric, distance = closest_surface_points(bent, mean_face, triangles)
    return MeshCorrespondence(triangles[triangle], barycentric, np.ones(MESH_POINT_COUNT), distance)
