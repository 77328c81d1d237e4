"""Fit the mesh→iBUG-68 correction of :mod:`stream_cari.model.layouts`.

Training faces: those annotated by dlib's 68-point predictor (iBUG's own
convention, silhouette jaw). The manually annotated faces are never used here,
so ``benchmarks/landmark_accuracy.py`` measures the correction on faces it was
not fitted to. Writes ``stream_cari/data/ibug68_from_mesh468.json``.

    python -m benchmarks.fit_landmark_map
"""

from __future__ import annotations

import json
import sys

import numpy as np

from benchmarks.common import REPO_ROOT, annotated_faces, shared_dir, track_annotated
from stream_cari.model.layouts import IBUG_POINT_COUNT, LandmarkLayout, yaw_cue
from stream_cari.vision.tracking import FaceTracker

#: Mesh points combined per iBUG point.
NEIGHBOUR_COUNT = 10
#: Ridge penalty pulling the weights towards the uncorrected mapping; chosen
#: by leave-one-out error on the training faces (see --sweep).
RIDGE = 0.01
OUTPUT = REPO_ROOT / "stream_cari" / "data" / "ibug68_from_mesh468.json"


def neighbourhoods(correspondence: list[list[int]], meshes: np.ndarray) -> np.ndarray:
    """For each iBUG point, its listed mesh points plus the nearest others.

    Nearness is measured on the mean of the training meshes after removing
    position and scale (3D, image-pixel units per eye distance).
    """
    centred = meshes - meshes.mean(axis=1, keepdims=True)
    scales = np.linalg.norm(centred[:, 33, :2] - centred[:, 263, :2], axis=1)
    mean_mesh = (centred / scales[:, None, None]).mean(axis=0)
    rows = []
    for ids in correspondence:
        anchor = mean_mesh[ids].mean(axis=0)
        order = np.argsort(np.linalg.norm(mean_mesh - anchor, axis=1))
        row = list(ids) + [int(i) for i in order if i not in ids][: NEIGHBOUR_COUNT - len(ids)]
        rows.append(row)
    return np.array(rows, np.int64)


def zero_sum_basis(size: int) -> np.ndarray:
    """Orthonormal basis (size, size-1) of vectors whose entries sum to 0."""
    q, _ = np.linalg.qr(np.column_stack([np.ones(size), np.eye(size)[:, : size - 1]]))
    return q[:, 1:]


def fit(base: LandmarkLayout, meshes: np.ndarray, targets: np.ndarray, scales: np.ndarray,
        ridge: float) -> LandmarkLayout:
    """Ridge fit of the weight changes; errors are measured per eye distance."""
    basis = zero_sum_basis(base.neighbours.shape[1])
    yaws = np.array([yaw_cue(m[:, :2]) for m in meshes])
    weights, yaw_weights = base.weights.copy(), np.zeros_like(base.weights)
    for k in range(IBUG_POINT_COUNT):
        points = meshes[:, base.neighbours[k], :2]                      # (F, K, 2)
        residual = (targets[:, k] - np.einsum("j,fjd->fd", base.weights[k], points)) / scales[:, None]
        projected = np.einsum("jb,fjd->fdb", basis, points) / scales[:, None, None]   # (F, 2, K-1)
        design = np.concatenate([projected, projected * yaws[:, None, None]], axis=2).reshape(-1, 2 * basis.shape[1])
        lhs = design.T @ design + ridge * np.eye(design.shape[1])
        alpha = np.linalg.solve(lhs, design.T @ residual.reshape(-1))
        weights[k] += basis @ alpha[: basis.shape[1]]
        yaw_weights[k] = basis @ alpha[basis.shape[1]:]
    return LandmarkLayout(base.neighbours, weights, yaw_weights)


def nme(layout: LandmarkLayout, meshes, targets, scales) -> float:
    predicted = np.stack([layout.ibug68(m) for m in meshes])
    return float((np.linalg.norm(predicted - targets, axis=2) / scales[:, None]).mean() * 100)


def main() -> int:
    faces = [f for f in annotated_faces() if not f.manual]
    if not faces:
        print(f"no training faces under {shared_dir()}", file=sys.stderr)
        return 1
    correspondence = json.loads(
        (shared_dir() / "assets/landmark-maps/mediapipe468_to_ibug68.json").read_text())["ibug68_to_mediapipe"]
    tracker = FaceTracker(layout=LandmarkLayout.load(corrected=False))
    meshes, targets, names = [], [], []
    for face in faces:
        result = track_annotated(face, tracker)
        if result:
            meshes.append(result.face.mesh468)
            targets.append(face.points)
            names.append(face.name)
    meshes, targets = np.stack(meshes).astype(np.float64), np.stack(targets)
    scales = np.linalg.norm(targets[:, 36] - targets[:, 45], axis=1)
    neighbours = neighbourhoods(correspondence, meshes)
    base = LandmarkLayout.from_correspondence(correspondence, neighbours)
    ridges = [0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5] if "--sweep" in sys.argv else [RIDGE]
    for ridge in ridges:
        held_out = []
        for i in range(len(meshes)):
            keep = np.arange(len(meshes)) != i
            layout = fit(base, meshes[keep], targets[keep], scales[keep], ridge)
            held_out.append(nme(layout, meshes[i:i + 1], targets[i:i + 1], scales[i:i + 1]))
        print(f"ridge {ridge}: leave-one-out NME {np.mean(held_out):.2f} % "
              f"(uncorrected {nme(base, meshes, targets, scales):.2f} %) on {len(meshes)} faces")
    layout = fit(base, meshes, targets, scales, RIDGE)
    OUTPUT.write_text(json.dumps({
        "description": "iBUG-68 points as affine combinations of MediaPipe face-mesh points; "
                       "see stream_cari/model/layouts.py",
        "correspondence_source": "PeizhiYan/Mediapipe_2_Dlib_Landmarks mp2dlib.py "
                                 "(commit 14e7480964c564b35debd878bde359c204388919), MIT",
        "fitted_by": "benchmarks/fit_landmark_map.py",
        "training_faces": names,
        "ridge": RIDGE,
        "correspondence": correspondence,
        "neighbours": neighbours.tolist(),
        "weights": np.round(layout.weights, 9).tolist(),
        "yaw_weights": np.round(layout.yaw_weights, 9).tolist(),
    }, indent=None))
    print(f"wrote {OUTPUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
