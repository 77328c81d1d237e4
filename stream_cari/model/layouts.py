"""Landmark layouts: face mesh (468) → iBUG-68 → the paper's sparse 60.

The starting correspondence (one or two mesh points per iBUG point) comes from
PeizhiYan/Mediapipe_2_Dlib_Landmarks (MIT). Its jaw is biased: mesh contour
points lie on the cheek surface while iBUG marks the silhouette, which moves
over the surface as the head turns. We correct every point with a learned
affine combination of its neighbouring mesh points whose weights depend
linearly on a yaw cue,

    p_k = Σ_j (w_kj + yaw · u_kj) m_j,   Σ_j w_kj = 1,   Σ_j u_kj = 0,

so the correction commutes with any 2D similarity (or affine map) of the image.
The weights are fitted by ``benchmarks/fit_landmark_map.py`` on faces annotated
by dlib's 68-point predictor and evaluated on manually annotated faces.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources

import numpy as np

IBUG_POINT_COUNT = 68
#: The paper's 60 points: iBUG-68 without the inner lip (points 60–67, 0-based).
SPARSE60_FROM_IBUG68 = np.arange(60)
IBUG_JAW = np.arange(0, 17)
IBUG_INNER = np.arange(17, 68)
#: iBUG outer eye corners, whose distance normalises errors (NME).
IBUG_RIGHT_EYE_OUTER, IBUG_LEFT_EYE_OUTER = 36, 45
#: Mesh points for the yaw cue: nose tip and the outer eye corners.
MESH_NOSE_TIP, MESH_RIGHT_EYE_OUTER, MESH_LEFT_EYE_OUTER = 1, 33, 263

MAP_RESOURCE = "ibug68_from_mesh468.json"


def yaw_cue(mesh_xy: np.ndarray) -> float:
    """Left–right asymmetry of the nose tip between the outer eye corners.

    ``(|n - r| - |n - l|) / (|n - r| + |n - l|)`` in 2D: 0 for a frontal face,
    towards ±1 as the head turns. Invariant to image similarity transforms.

    Parameters
    ----------
    mesh_xy : ndarray, shape (468, 2)
    """
    nose = mesh_xy[MESH_NOSE_TIP]
    to_right = float(np.linalg.norm(nose - mesh_xy[MESH_RIGHT_EYE_OUTER]))
    to_left = float(np.linalg.norm(nose - mesh_xy[MESH_LEFT_EYE_OUTER]))
    return (to_right - to_left) / max(to_right + to_left, 1e-9)


@dataclass(frozen=True)
class LandmarkLayout:
    """Mesh-to-iBUG-68 mapping.

    Attributes
    ----------
    neighbours : ndarray, shape (68, K), int64
        Mesh ids combined for each iBUG point.
    weights : ndarray, shape (68, K), float64
        Affine weights at yaw 0 (rows sum to 1).
    yaw_weights : ndarray, shape (68, K), float64
        Change of the weights per unit of :func:`yaw_cue` (rows sum to 0).
    """

    neighbours: np.ndarray
    weights: np.ndarray
    yaw_weights: np.ndarray

    def __post_init__(self) -> None:
        for name in ("neighbours", "weights", "yaw_weights"):
            shape = getattr(self, name).shape
            if len(shape) != 2 or shape[0] != IBUG_POINT_COUNT:
                raise ValueError(f"{name} must have shape (68, K), got {shape}")
        if not np.allclose(self.weights.sum(axis=1), 1.0, atol=1e-6):
            raise ValueError("weights rows must sum to 1 (affine combinations)")
        if not np.allclose(self.yaw_weights.sum(axis=1), 0.0, atol=1e-6):
            raise ValueError("yaw_weights rows must sum to 0")

    @staticmethod
    def from_correspondence(correspondence: list[list[int]], neighbours: np.ndarray) -> "LandmarkLayout":
        """The uncorrected mapping: each iBUG point the mean of its listed mesh points.

        ``neighbours`` (68, K) must contain each row's listed points.
        """
        weights = np.zeros(neighbours.shape)
        for k, ids in enumerate(correspondence):
            for mesh_id in ids:
                weights[k, list(neighbours[k]).index(mesh_id)] += 1.0 / len(ids)
        return LandmarkLayout(np.asarray(neighbours, np.int64), weights, np.zeros(neighbours.shape))

    @staticmethod
    def load(corrected: bool = True) -> "LandmarkLayout":
        """The packaged mapping; ``corrected=False`` gives the raw correspondence."""
        data = json.loads(resources.files("stream_cari.data").joinpath(MAP_RESOURCE).read_text())
        neighbours = np.array(data["neighbours"], np.int64)
        if not corrected:
            return LandmarkLayout.from_correspondence(data["correspondence"], neighbours)
        return LandmarkLayout(neighbours, np.array(data["weights"]), np.array(data["yaw_weights"]))

    def ibug68(self, mesh: np.ndarray) -> np.ndarray:
        """iBUG-68 points, shape (68, 2), float32, from mesh points (468, 2 or 3)."""
        mesh_xy = np.asarray(mesh, np.float64)[:, :2]
        weights = self.weights + yaw_cue(mesh_xy) * self.yaw_weights
        return np.einsum("kj,kjd->kd", weights, mesh_xy[self.neighbours]).astype(np.float32)

    @staticmethod
    def sparse60(ibug68: np.ndarray) -> np.ndarray:
        """The paper's 60-point layout (68 minus 60–67), shape (60, 2)."""
        return ibug68[SPARSE60_FROM_IBUG68]
