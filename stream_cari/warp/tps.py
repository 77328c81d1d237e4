"""3D thin-plate spline (Bookstein 1989) with a cached factorization.

The warp of a point p is

    f(p) = a₀ + A p + Σ_j w_j U(|p − s_j|),   U(r) = r  (the 3D biharmonic kernel),

where the n anchors s_j map exactly to the targets t_j and the affine part
absorbs what a linear map can do (Σ w_j = 0, Σ w_j s_jᵀ = 0). The
coefficients solve the (n + 4) × (n + 4) system

    [ K  P ] [w]   [t]
    [ Pᵀ 0 ] [a] = [0],   K_ij = U(|s_i − s_j|),  P = [1 s].

The system depends only on the anchors — for us the GFM's 60 sparse vertices
— so it is LU-factored once in float64; and for a fixed set of dense points
(the GFM's vertices) the whole map from targets to warped points is one
matrix D (m × n), D = E L⁻¹[:, :n] with E = [U(|p − s_j|)  1  p]. A frame then
costs one product, D · targets.

Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lu_factor, lu_solve
from scipy.spatial.distance import cdist

AFFINE_TERMS = 4
#: Systems worse conditioned than this lose more than ~4 of float64's 16 digits.
MAX_CONDITION = 1e12


def _check_points(name: str, points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{name} must be finite")
    return points


def kernel_rows(points: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """E = [U(|p − s_j|)  1  p], shape (m, n + 4), float64."""
    return np.hstack([cdist(points, anchors), np.ones((points.shape[0], 1)), points])


def system_matrix(anchors: np.ndarray) -> np.ndarray:
    """L = [[K, P], [Pᵀ, 0]], shape (n + 4, n + 4), float64."""
    count = anchors.shape[0]
    system = np.zeros((count + AFFINE_TERMS, count + AFFINE_TERMS))
    system[:count, :count] = cdist(anchors, anchors)
    affine = np.hstack([np.ones((count, 1)), anchors])
    system[:count, count:] = affine
    system[count:, :count] = affine.T
    return system


class ThinPlateSpline:
    """A 3D TPS from fixed anchors, factored once.

    Parameters
    ----------
    anchors : ndarray, shape (n, 3)
        Source points s_j (model cm); n ≥ 5 and not all coplanar, or the
        system is singular.
    points : ndarray, shape (m, 3), optional
        Dense points to precompute the evaluation matrix for (the GFM's
        vertices); :meth:`warp_points` then costs one product.

    Raises
    ------
    ValueError
        Bad shapes, non-finite values, or anchors that give a singular system
        (duplicates, or all on one plane).
    """

    def __init__(self, anchors: np.ndarray, points: np.ndarray | None = None) -> None:
        self.anchors = _check_points("anchors", anchors)
        if self.anchors.shape[0] < AFFINE_TERMS + 1:
            raise ValueError(f"anchors must hold at least {AFFINE_TERMS + 1} points, got {self.anchors.shape[0]}")
        system = system_matrix(self.anchors)
        condition = np.linalg.cond(system)
        if not np.isfinite(condition) or condition > MAX_CONDITION:
            raise ValueError(f"anchors give a singular TPS system (condition {condition:.1e}: "
                             "duplicate or coplanar points)")
        self._factor = lu_factor(system)
        self.points: np.ndarray | None = None
        self._dense_map: np.ndarray | None = None
        if points is not None:
            self.points = _check_points("points", points)
            # D = E L⁻¹[:, :n]: L is symmetric, so (L⁻¹ Eᵀ)ᵀ; stored transposed (n × m), so that each
            # output coordinate is a vector–matrix product over contiguous rows.
            inverse_rows = lu_solve(self._factor, kernel_rows(self.points, self.anchors).T)
            self._dense_map = np.ascontiguousarray(inverse_rows[: self.anchors.shape[0]])

    @property
    def anchor_count(self) -> int:
        return int(self.anchors.shape[0])

    def coefficients(self, targets: np.ndarray) -> np.ndarray:
        """Kernel weights and affine part for ``targets``; shape (n + 4, 3).

        Rows 0…n−1 are w_j, then a₀ and the three rows of Aᵀ.
        """
        targets = self._check_targets(targets)
        rhs = np.zeros((self.anchor_count + AFFINE_TERMS, 3))
        rhs[: self.anchor_count] = targets
        return lu_solve(self._factor, rhs)

    def warp(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Warp arbitrary points; (m, 3) → (m, 3), cm."""
        points = _check_points("points", points)
        return kernel_rows(points, self.anchors) @ self.coefficients(targets)

    def warp_points(self, targets: np.ndarray) -> np.ndarray:
        """Warp the precomputed dense points to ``targets``: one product.

        Parameters
        ----------
        targets : ndarray, shape (n, 3)
            Where the anchors go, cm.

        Returns
        -------
        ndarray, shape (m, 3), float64
            A transposed view of a (3, m) array.
        """
        if self._dense_map is None:
            raise ValueError("no dense points were given to ThinPlateSpline(points=...)")
        coordinates = np.ascontiguousarray(self._check_targets(targets).T)
        warped = np.empty((3, self._dense_map.shape[1]))
        # Three matrix–vector products (BLAS dgemv) rather than one (3 × n)·(n × m) product: OpenBLAS's
        # gemm first copies the whole n × m map into its packed layout, which costs more than it saves.
        for axis in range(3):
            np.dot(coordinates[axis], self._dense_map, out=warped[axis])
        return warped.T

    def _check_targets(self, targets: np.ndarray) -> np.ndarray:
        targets = np.asarray(targets, np.float64)
        if targets.shape != self.anchors.shape:
            raise ValueError(f"targets must have shape {self.anchors.shape}, got {targets.shape}")
        return targets
