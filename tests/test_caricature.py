"""Exaggeration of the sparse face (eq. 13–16) on hand-made point sets."""

import numpy as np
import pytest

from stream_cari.model.sparse import ORGANS
from stream_cari.warp.caricature import CaricatureParams, caricature_sparse, exaggerate_difference


def faces(seed=0):
    rng = np.random.default_rng(seed)
    mean = rng.normal(0.0, 5.0, (60, 3))
    return mean, mean + rng.normal(0.0, 0.4, (60, 3))


@pytest.mark.parametrize("style", ["global", "local", "balanced"])
def test_strength_zero_reproduces_the_fitted_face(style):
    mean, person = faces()
    np.testing.assert_allclose(caricature_sparse(mean, person, CaricatureParams.from_style(style, strength=0.0)),
                               person, atol=1e-12)


def test_global_rule_pushes_only_large_differences():
    mean = np.zeros((4, 3))
    person = np.array([[1.0, 0.0, 0.0], [0.1, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    strengths = np.full(4, 1.0)
    symmetric = exaggerate_difference(mean, person, strengths, "symmetric")
    # Threshold per axis: 20 % of the largest |difference| (x: 0.2, y: 0.1); b = 1 + strength = 2.
    np.testing.assert_allclose(symmetric, [[2, 0, 0], [0.1, 0, 0], [-2, 0, 0], [0, 1.0, 0]])
    positive = exaggerate_difference(mean, person, strengths, "positive")
    np.testing.assert_allclose(positive, [[2, 0, 0], [0.1, 0, 0], [-1, 0, 0], [0, 1.0, 0]])


def test_local_shape_ignores_where_an_organ_sits():
    mean, _ = faces(1)
    person = mean.copy()
    person[ORGANS["nose"]] += [0.8, -0.5, 0.3]  # the nose moved, its shape unchanged
    local = caricature_sparse(mean, person, CaricatureParams.from_style("local", strength=2.0))
    np.testing.assert_allclose(local, person, atol=1e-12)
    global_ = caricature_sparse(mean, person, CaricatureParams.from_style("global", strength=2.0))
    assert np.abs(global_[ORGANS["nose"]] - person[ORGANS["nose"]]).max() > 0.5


def test_blend_is_linear_in_the_local_weight():
    mean, person = faces(2)
    g = caricature_sparse(mean, person, CaricatureParams(strength=1.5, local_weight=0.0))
    l = caricature_sparse(mean, person, CaricatureParams(strength=1.5, local_weight=1.0))
    b = caricature_sparse(mean, person, CaricatureParams(strength=1.5, local_weight=0.3))
    np.testing.assert_allclose(b, 0.7 * g + 0.3 * l, atol=1e-12)


def test_organ_weight_zero_freezes_that_organ():
    mean, person = faces(3)
    weights = CaricatureParams().organ_weights | {"mouth": 0.0}
    result = caricature_sparse(mean, person, CaricatureParams(strength=2.0, organ_weights=weights))
    np.testing.assert_allclose(result[ORGANS["mouth"]], person[ORGANS["mouth"]], atol=1e-12)
    assert np.abs(result[ORGANS["nose"]] - person[ORGANS["nose"]]).max() > 0.1


@pytest.mark.parametrize("kwargs, name", [({"strength": -1.0}, "strength"), ({"local_weight": 1.5}, "local_weight"),
                                          ({"threshold": "both"}, "threshold"),
                                          ({"organ_weights": {"ear": 1.0}}, "organ_weights")])
def test_bad_parameters_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        CaricatureParams(**kwargs)


def test_bad_style_and_shape_are_named():
    with pytest.raises(ValueError, match="style"):
        CaricatureParams.from_style("cubist")
    with pytest.raises(ValueError, match="person"):
        caricature_sparse(np.zeros((60, 3)), np.zeros((68, 3)), CaricatureParams())
