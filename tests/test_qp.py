"""The box-constrained QP against scipy's bounded least squares."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from stream_cari.fitting.qp import solve_box_qp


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
