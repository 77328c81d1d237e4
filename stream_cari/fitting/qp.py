"""A small box-constrained convex quadratic program.

    minimise ½ xᵀ H x − gᵀ x   subject to   lower ≤ x ≤ upper

with H symmetric positive definite (a fit's normal matrix plus its prior).
Solved by the primal–dual active-set method (Hintermüller, Ito & Kunisch,
SIAM J. Optim. 2002): guess which variables sit at a bound from the current
point and gradient, solve the equality-constrained problem on the rest, and
repeat until the guess stops changing — a semismooth Newton method that for
the fit's ~50 variables ends in two to five linear solves. When it has not
settled after ``MAX_STEPS`` it falls back to projected Newton steps with
backtracking, which always decrease the objective. ``scipy.optimize.
lsq_linear`` (BVLS) gives the same answer many times slower; the tests compare
the two.

Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

MAX_STEPS = 12
MAX_FALLBACK_STEPS = 30
MAX_BACKTRACKS = 30
#: KKT tolerance on the gradient, relative to the Hessian's diagonal.
GRADIENT_TOLERANCE = 1e-10


def clip(values: np.ndarray, lower, upper) -> np.ndarray:
    """``values`` limited to ``[lower, upper]`` (arrays or scalars): ``np.clip`` without its
    argument handling, which costs twice the arithmetic on the fit's 50–100 values."""
    return np.minimum(np.maximum(values, lower), upper)


def add_to_diagonal(matrix: np.ndarray, value, start: int = 0, stop: int | None = None) -> None:
    """``matrix[i, i] += value`` for ``start <= i < stop`` (default: all), in place.

    Through a strided view of the diagonal: for a prior or ridge on a 50–110-row
    matrix, adding ``value * np.eye(n)`` costs more than the rest of the update.

    Raises
    ------
    ValueError
        When ``matrix`` is not square and C-contiguous (the view would be a copy).
    """
    size = matrix.shape[0]
    if matrix.shape != (size, size) or not matrix.flags.c_contiguous:
        raise ValueError(f"matrix must be square and C-contiguous, got shape {matrix.shape}")
    stop = size if stop is None else stop
    matrix.reshape(-1)[start * (size + 1): stop * (size + 1): size + 1] += value


def cholesky(matrix: np.ndarray) -> np.ndarray:
    """The upper Cholesky factor of a symmetric positive definite matrix, (n, n) float64.

    LAPACK's ``dpotrf`` directly: for the fit's 50–110-row systems
    ``scipy.linalg.cho_factor``'s argument checks cost as much as the factoring.

    Raises
    ------
    numpy.linalg.LinAlgError
        When ``matrix`` is not positive definite.
    """
    factor, info = lapack.dpotrf(matrix, lower=False, clean=True)
    if info != 0:
        raise np.linalg.LinAlgError(f"matrix is not positive definite (LAPACK dpotrf info {info})")
    return factor


def cholesky_solve(factor: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve ``(UᵀU) x = rhs`` for the factor U of :func:`cholesky`; rhs (n,) or (n, k)."""
    solution, info = lapack.dpotrs(factor, rhs, lower=False)
    if info != 0:
        raise np.linalg.LinAlgError(f"bad argument {-info} to LAPACK dpotrs")
    return solution


def whiten(factor: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``U⁻ᵀ rhs`` for the factor U of :func:`cholesky`: half of :func:`cholesky_solve`.

    With W = U⁻ᵀ C, ``Cᵀ H⁻¹ C`` is ``WᵀW``: a Schur complement needs one
    triangular solve, not two.
    """
    solution, info = lapack.dtrtrs(factor, rhs, lower=False, trans=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"singular factor (LAPACK dtrtrs info {info})")
    return solution


def _solve_with_bounds(hessian, linear, x, at_bound):
    """x with the ``at_bound`` entries kept and the others minimising the objective."""
    free = (~at_bound).nonzero()[0]
    result = x.copy()
    if free.size:
        # Only held entries away from zero move the rest (most expression weights sit at 0).
        pushing = (at_bound & (x != 0.0)).nonzero()[0]
        free_rows = hessian.take(free, axis=0)
        rhs = linear[free] - free_rows.take(pushing, axis=1) @ x[pushing]
        result[free] = cholesky_solve(cholesky(free_rows.take(free, axis=1)), rhs)
    return result


def _objective(hessian, linear, x) -> float:
    return 0.5 * float(x @ hessian @ x) - float(linear @ x)


def solve_box_qp(hessian: np.ndarray, linear: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 start: np.ndarray | None = None) -> np.ndarray:
    """Minimise ``½ xᵀHx − linear·x`` within the box.

    Parameters
    ----------
    hessian : ndarray, shape (n, n)
        Symmetric positive definite.
    linear : ndarray, shape (n,)
    lower, upper : ndarray, shape (n,)
        Bounds with ``lower <= upper``; ``-inf``/``inf`` for free variables.
    start : ndarray, shape (n,), optional
        A guess (a previous frame's answer); it only seeds the active set.

    Returns
    -------
    ndarray, shape (n,), float64
        The minimiser, inside the box.
    """
    hessian = np.asarray(hessian, np.float64)
    linear = np.asarray(linear, np.float64)
    n = linear.size
    if hessian.shape != (n, n):
        raise ValueError(f"hessian must have shape ({n}, {n}), got {hessian.shape}")
    if lower.shape != (n,) or upper.shape != (n,):
        raise ValueError(f"lower and upper must have shape ({n},), got {lower.shape} and {upper.shape}")
    if (lower > upper).any():
        raise ValueError("lower must be <= upper everywhere")
    diagonal = hessian.diagonal().copy()
    tolerance = GRADIENT_TOLERANCE * max(float(diagonal.max()), 1.0)
    x = clip(start if start is not None else np.zeros(n), lower, upper)
    at_lower = at_upper = np.zeros(n, bool)
    for step in range(MAX_STEPS):
        if step == 0 and start is not None:
            # A previous frame's answer: its bounds are the best first guess (the problem moved little).
            new_lower, new_upper = x <= lower, x >= upper
        else:
            gradient = hessian @ x - linear
            # Predict the active sets from x and the multiplier estimate (the gradient).
            new_lower = gradient - diagonal * (x - lower) > 0
            new_upper = gradient + diagonal * (upper - x) < 0
            # XOR of the boolean sets: np.array_equal's checks cost more than comparing 50 flags.
            settled = not ((new_lower ^ at_lower).any() or ((new_upper & ~new_lower) ^ at_upper).any())
            if step > 0 and settled:
                return x
        at_lower, at_upper = new_lower, new_upper & ~new_lower
        x = np.where(at_lower, lower, np.where(at_upper, upper, x))
        x = _solve_with_bounds(hessian, linear, x, at_lower | at_upper)
    if np.all((x >= lower) & (x <= upper)):
        gradient = hessian @ x - linear
        kkt = np.where(x <= lower, np.minimum(gradient, 0), np.where(x >= upper, np.maximum(gradient, 0), gradient))
        if np.max(np.abs(kkt)) <= tolerance:
            return x
    return _projected_newton(hessian, linear, lower, upper, clip(x, lower, upper))


def _projected_newton(hessian, linear, lower, upper, x):
    """Projected Newton with backtracking (Bertsekas 1982): slower, always descends."""
    value = _objective(hessian, linear, x)
    for _ in range(MAX_FALLBACK_STEPS):
        gradient = hessian @ x - linear
        held = ((x <= lower) & (gradient > 0)) | ((x >= upper) & (gradient < 0))
        direction = _solve_with_bounds(hessian, linear, x, held) - x
        step = 1.0
        for _ in range(MAX_BACKTRACKS):
            candidate = clip(x + step * direction, lower, upper)
            candidate_value = _objective(hessian, linear, candidate)
            if candidate_value <= value:
                break
            step *= 0.5
        else:
            return x
        if np.max(np.abs(candidate - x)) <= 1e-12:
            return candidate
        x, value = candidate, candidate_value
    return x
