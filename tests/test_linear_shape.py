"""mean + B α + C β against a deliberately naive sum, in every layout, with its kept identity shape."""

import numpy as np
import pytest

from stream_cari.model.linear_shape import LAYOUTS, LinearShape

VERTICES, MODES, BLENDSHAPES = 40, 7, 5


def model_arrays(dtype=np.float64, seed=0):
    rng = np.random.default_rng(seed)
    mean = rng.normal(0.0, 5.0, (VERTICES, 3)).astype(dtype)
    identity = rng.normal(0.0, 0.3, (MODES, VERTICES, 3)).astype(dtype)
    expression = rng.normal(0.0, 0.2, (BLENDSHAPES, VERTICES, 3)).astype(dtype)
    return mean, identity, expression


def naive_shape(mean, identity, expression, alpha, beta):
    """One vertex, one coordinate, one term at a time, in float64."""
    shape = np.zeros(mean.shape)
    for vertex in range(mean.shape[0]):
        for axis in range(3):
            total = float(mean[vertex, axis])
            for k in range(identity.shape[0]):
                total += float(alpha[k]) * float(identity[k, vertex, axis])
            for e in range(expression.shape[0]):
                total += float(beta[e]) * float(expression[e, vertex, axis])
            shape[vertex, axis] = total
    return shape


def coefficients(seed=1):
    rng = np.random.default_rng(seed)
    return rng.standard_normal(MODES), rng.uniform(0.0, 1.0, BLENDSHAPES)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("dtype, tolerance", [(np.float64, 1e-12), (np.float32, 1e-5)])
def test_every_layout_equals_the_naive_sum(layout, dtype, tolerance):
    mean, identity, expression = model_arrays(dtype)
    alpha, beta = coefficients()
    shape = LinearShape(mean, identity, expression, layout=layout)
    expected = naive_shape(mean, identity, expression, alpha, beta)
    result = shape.shape(alpha, beta)
    assert result.dtype == dtype and result.shape == (VERTICES, 3)
    np.testing.assert_allclose(result, expected, rtol=tolerance, atol=tolerance)
    np.testing.assert_allclose(shape.neutral(alpha), naive_shape(mean, identity, expression, alpha, 0 * beta),
                               rtol=tolerance, atol=tolerance)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_chosen_rows_and_rows_per_call_are_those_rows_of_the_whole_shape(layout):
    mean, identity, expression = model_arrays()
    alpha, beta = coefficients()
    expected = naive_shape(mean, identity, expression, alpha, beta)
    rows = np.array([3, 4, 10, 11, 12, 30, 39])
    subset = LinearShape(mean, identity, expression, rows=rows, layout=layout)
    np.testing.assert_array_equal(subset.mean, mean[rows])
    np.testing.assert_allclose(subset.shape(alpha, beta), expected[rows], rtol=1e-12, atol=1e-12)
    picked = np.array([6, 0, 2])
    np.testing.assert_allclose(subset.shape(alpha, beta, picked), expected[rows[picked]], rtol=1e-12, atol=1e-12)


def test_the_kept_neutral_is_reused_for_the_same_identity_only():
    mean, identity, expression = model_arrays()
    alpha, beta = coefficients()
    shape = LinearShape(mean, identity, expression)
    neutral = shape.neutral(alpha)
    assert shape.neutral(alpha.copy()) is neutral
    assert not neutral.flags.writeable
    moved = alpha.copy()
    moved[2] += 1e-12
    assert shape.neutral(moved) is not neutral
    # A shape with the kept identity equals one computed afresh, bit for bit.
    kept = shape.shape(alpha, beta)
    np.testing.assert_array_equal(kept, LinearShape(mean, identity, expression).shape(alpha, beta))
    shape.reset()
    assert shape.neutral(moved) is not neutral


def test_a_reuse_tolerance_keeps_the_neutral_until_a_coefficient_moves_past_it():
    mean, identity, expression = model_arrays(np.float32)
    alpha, _ = coefficients()
    shape = LinearShape(mean, identity, expression, layout="modes_first", identity_reuse=0.05)
    neutral = shape.neutral(alpha)
    assert shape.neutral(alpha + 0.04) is neutral
    assert shape.neutral(alpha + 0.06) is not neutral


@pytest.mark.parametrize("change, words", [
    ({"layout": "rows_first"}, "layout must be one of"),
    ({"identity_reuse": -1.0}, "identity_reuse"),
    ({"identity_reuse": float("nan")}, "identity_reuse"),
])
def test_bad_settings_name_the_argument(change, words):
    with pytest.raises(ValueError, match=words):
        LinearShape(*model_arrays(), **change)


def test_bad_arrays_and_coefficients_name_the_argument():
    mean, identity, expression = model_arrays()
    with pytest.raises(ValueError, match="mean must have shape"):
        LinearShape(mean[:, :2], identity, expression)
    with pytest.raises(ValueError, match="expression must have shape"):
        LinearShape(mean, identity, expression[:, :-1])
    with pytest.raises(ValueError, match="identity must have mean's dtype"):
        LinearShape(mean, identity.astype(np.float32), expression)
    shape = LinearShape(mean, identity, expression)
    alpha, beta = coefficients()
    with pytest.raises(ValueError, match=r"identity must have shape \(7,\)"):
        shape.neutral(alpha[:-1])
    with pytest.raises(ValueError, match=r"expression must have shape \(5,\)"):
        shape.shape(alpha, np.append(beta, 0.0))
