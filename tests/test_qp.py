"""The box-constrained QP against scipy's bounded least squares."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from stream_cari.fitting.qp import add_to_diagonal, clip, solve_box_qp


def problem(seed, rows=120, columns=53):
    rng = np.random.default_rng(seed)
    design = rng.normal(size=(rows, columns)) * rng.uniform(0.1, 3.0, columns)
    target = rng.normal(size=rows) * 3.0
    return design, target


@pytest.mark.parametrize("seed", range(20))
def test_matches_bounded_least_squares(seed):
    design, target = problem(seed)
    columns = design.shape[1]
    ridge = 0.5
    expected = lsq_linear(np.vstack([design, np.sqrt(ridge) * np.eye(columns)]),
                          np.concatenate([target, np.zeros(columns)]), bounds=(0, 1), method="bvls", tol=1e-14).x
    found = solve_box_qp(design.T @ design + ridge * np.eye(columns), design.T @ target,
                         np.zeros(columns), np.ones(columns))
    np.testing.assert_allclose(found, expected, atol=1e-9)
    assert np.all((found >= 0) & (found <= 1))


def test_the_start_only_seeds_the_active_set():
    design, target = problem(99)
    columns = design.shape[1]
    hessian, linear = design.T @ design + np.eye(columns), design.T @ target
    cold = solve_box_qp(hessian, linear, np.zeros(columns), np.ones(columns))
    warm = solve_box_qp(hessian, linear, np.zeros(columns), np.ones(columns),
                        start=np.random.default_rng(0).uniform(0, 1, columns))
    np.testing.assert_allclose(warm, cold, atol=1e-10)


def test_unbounded_variables_give_the_linear_solution():
    design, target = problem(5, columns=10)
    hessian, linear = design.T @ design + np.eye(10), design.T @ target
    found = solve_box_qp(hessian, linear, np.full(10, -np.inf), np.full(10, np.inf))
    np.testing.assert_allclose(found, np.linalg.solve(hessian, linear), atol=1e-10)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="hessian"):
        solve_box_qp(np.eye(3), np.zeros(4), np.zeros(4), np.ones(4))
    with pytest.raises(ValueError, match="lower"):
        solve_box_qp(np.eye(2), np.zeros(2), np.ones(2), np.zeros(2))


def test_add_to_diagonal_touches_only_its_range_and_refuses_a_copy():
    matrix = np.arange(25.0).reshape(5, 5)
    expected = matrix.copy()
    expected[[1, 2, 3], [1, 2, 3]] += 0.5
    add_to_diagonal(matrix, 0.5, start=1, stop=4)
    np.testing.assert_array_equal(matrix, expected)
    add_to_diagonal(matrix, 1.0)
    np.testing.assert_array_equal(np.diag(matrix), np.diag(expected) + 1.0)
    with pytest.raises(ValueError, match="C-contiguous"):
        add_to_diagonal(np.zeros((6, 6))[::2, ::2], 1.0)
    with pytest.raises(ValueError, match="square"):
        add_to_diagonal(np.zeros((3, 4)), 1.0)


def test_clip_equals_numpy_clip():
    values = np.random.default_rng(0).normal(size=50)
    lower, upper = np.full(50, -0.5), np.linspace(0.0, 1.0, 50)
    np.testing.assert_array_equal(clip(values, lower, upper), np.clip(values, lower, upper))
    np.testing.assert_array_equal(clip(values, -0.2, 0.3), np.clip(values, -0.2, 0.3))
