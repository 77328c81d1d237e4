"""Scaled-orthographic camera: pose from 2D–3D correspondences.

The paper aligns its sparse face to the photo with a scale c and an offset d
(eq. 4), assuming a frontal face. For video we add the rotation: the weak-
perspective camera

    x = s Π R X + t,   Π = [[1, 0, 0], [0, −1, 0]]

maps model points X (cm, y up) to image pixels (y down); s is in pixels per
centimetre, t in pixels. The pose is found as in eos's
``estimate_orthographic_projection_linear``: one linear least-squares solve
for the 2×4 affine camera, then the nearest rotation by SVD with the
determinant fixed to +1, then scale and translation again for that rotation.

Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np

from stream_cari.types import FLIP_Y, Pose

def rotation_from_vector(rotation_vector: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the rotation by |ω| radians about ω; shape (3,) → (3, 3)."""
    # Scalar arithmetic, then one array: this runs every frame, and numpy's per-call cost dominates 3 × 3 work.
    x, y, z = (float(value) for value in rotation_vector)
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = x / angle, y / angle, z / angle
    sine, versine = math.sin(angle), 1.0 - math.cos(angle)
    return np.array([
        [1.0 - versine * (y * y + z * z), versine * x * y - sine * z, versine * x * z + sine * y],
        [versine * x * y + sine * z, 1.0 - versine * (x * x + z * z), versine * y * z - sine * x],
        [versine * x * z - sine * y, versine * y * z + sine * x, 1.0 - versine * (x * x + y * y)],
    ])


#: Newton steps of :func:`nearest_rotation` before it gives up and uses the SVD.
POLAR_NEWTON_STEPS = 8


def nearest_rotation(matrix: np.ndarray) -> np.ndarray:
    """The rotation closest to ``matrix`` in Frobenius norm, (3, 3) → (3, 3).

    For a matrix near a rotation (a smoothed one, every frame) Newton's
    iteration for the polar factor, X ← (X + X⁻ᵀ)/2 (Higham 1986), converges
    quadratically to the same rotation as the SVD, in scalar arithmetic: the
    SVD's per-call cost is ten times the 3 × 3 work. Anything else (a
    reflection, a singular or far-off matrix) takes the SVD, determinant +1.
    """
    a, b, c, d, e, f, g, h, i = np.asarray(matrix, np.float64).reshape(-1).tolist()
    for _ in range(POLAR_NEWTON_STEPS):
        # X⁻ᵀ = cofactor(X) / det(X).
        ca, cb, cc = e * i - f * h, f * g - d * i, d * h - e * g
        cd, ce, cf = c * h - b * i, a * i - c * g, b * g - a * h
        cg, ch, ci = b * f - c * e, c * d - a * f, a * e - b * d
        determinant = a * ca + b * cb + c * cc
        if not determinant > 1e-6:
            break
        k = 1.0 / determinant
        change = max(abs(a - ca * k), abs(b - cb * k), abs(c - cc * k), abs(d - cd * k), abs(e - ce * k),
                     abs(f - cf * k), abs(g - cg * k), abs(h - ch * k), abs(i - ci * k))
        a, b, c = 0.5 * (a + ca * k), 0.5 * (b + cb * k), 0.5 * (c + cc * k)
        d, e, f = 0.5 * (d + cd * k), 0.5 * (e + ce * k), 0.5 * (f + cf * k)
        g, h, i = 0.5 * (g + cg * k), 0.5 * (h + ch * k), 0.5 * (i + ci * k)
        # The step is half the distance between X and X⁻ᵀ, and the error after it is of the order
        # of that distance squared: below 1e-8 the result is a rotation to rounding.
        if change <= 1e-8:
            return np.array([[a, b, c], [d, e, f], [g, h, i]])
    return _nearest_rotation_svd(matrix)


def _nearest_rotation_svd(matrix: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(matrix)
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return u @ fix @ vt


def estimate_pose(image_points: np.ndarray, model_points: np.ndarray,
                  weights: np.ndarray | None = None) -> Pose:
    """Scaled-orthographic pose from 2D–3D point pairs (linear; no iteration).

    Parameters
    ----------
    image_points : ndarray, shape (N, 2)
        Pixels, y down.
    model_points : ndarray, shape (N, 3)
        Model space, cm. N ≥ 4, not all coplanar for a unique rotation.
    weights : ndarray, shape (N,), optional
        Non-negative per-point weights (0 drops a point).

    Returns
    -------
    Pose
    """
    image_points = np.asarray(image_points, np.float64)
    model_points = np.asarray(model_points, np.float64)
    if image_points.ndim != 2 or image_points.shape[1] != 2:
        raise ValueError(f"image_points must have shape (N, 2), got {image_points.shape}")
    if model_points.shape != (image_points.shape[0], 3):
        raise ValueError(f"model_points must have shape ({image_points.shape[0]}, 3), got {model_points.shape}")
    count = image_points.shape[0]
    root_w = np.sqrt(np.ones(count) if weights is None else np.asarray(weights, np.float64))
    if np.count_nonzero(root_w) < 4:
        raise ValueError(f"need at least 4 points with non-zero weight, got {np.count_nonzero(root_w)}")
    # Affine camera rows a1, a2 (each 4 values) from [X 1] a = (x, −y): a (2N × 8) problem
    # that splits into two (N × 4) solves with the same matrix.
    homogeneous = np.hstack([model_points, np.ones((count, 1))]) * root_w[:, None]
    targets = (image_points * np.array([1.0, -1.0])) * root_w[:, None]
    # Normal equations (4 × 4): far cheaper than an SVD-based lstsq for 60 points.
    affine = np.linalg.solve(homogeneous.T @ homogeneous, homogeneous.T @ targets)
    row1, row2 = affine[:3, 0], affine[:3, 1]
    norm1, norm2 = np.linalg.norm(row1), np.linalg.norm(row2)
    if norm1 == 0.0 or norm2 == 0.0:
        raise ValueError("degenerate correspondences: the points do not span the image")
    row1, row2 = row1 / norm1, row2 / norm2
    rotation = nearest_rotation(np.vstack([row1, row2, np.cross(row1, row2)]))
    return refine_scale_translation(image_points, model_points, rotation, root_w ** 2)


def refine_scale_translation(image_points: np.ndarray, model_points: np.ndarray, rotation: np.ndarray,
                             weights: np.ndarray) -> Pose:
    """Least-squares scale and translation for a fixed rotation.

    Parameters
    ----------
    image_points : ndarray, shape (N, 2)
    model_points : ndarray, shape (N, 3)
    rotation : ndarray, shape (3, 3)
    weights : ndarray, shape (N,)
    """
    rotated = model_points @ (FLIP_Y @ rotation).T
    total = weights.sum()
    mean_rotated = weights @ rotated / total
    mean_image = weights @ image_points / total
    centred_r, centred_i = rotated - mean_rotated, image_points - mean_image
    weighted_r = centred_r * weights[:, None]
    denominator = float(np.vdot(weighted_r, centred_r))
    scale = float(np.vdot(weighted_r, centred_i)) / denominator if denominator > 0 else 0.0
    if scale <= 0.0:
        raise ValueError("degenerate correspondences: no positive scale fits the points")
    return Pose(rotation=rotation, translation=mean_image - scale * mean_rotated, scale=scale)
