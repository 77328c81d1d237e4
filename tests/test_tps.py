"""The 3D thin-plate spline: exact anchors, affine reproduction, cached equals naive."""

import numpy as np
import pytest

from stream_cari.warp.tps import ThinPlateSpline


def anchors(seed=0, count=60):
    return np.random.default_rng(seed).normal(0.0, 5.0, (count, 3))


def naive_tps(source, target, points):
    """Bookstein's system written out with loops, solved from scratch."""
    count = len(source)
    system = np.zeros((count + 4, count + 4))
    for i in range(count):
        for j in range(count):
            system[i, j] = np.sqrt(np.sum((source[i] - source[j]) ** 2))
        system[i, count] = 1.0
        system[i, count + 1:] = source[i]
        system[count, i] = 1.0
        system[count + 1:, i] = source[i]
    rhs = np.zeros((count + 4, 3))
    rhs[:count] = target
    weights = np.linalg.solve(system, rhs)
    warped = np.zeros((len(points), 3))
    for k, point in enumerate(points):
        kernel = np.sqrt(np.sum((source - point) ** 2, axis=1))
        warped[k] = kernel @ weights[:count] + weights[count] + point @ weights[count + 1:]
    return warped


def test_anchors_map_exactly():
    source = anchors()
    target = source + np.random.default_rng(1).normal(0, 1.0, source.shape)
    tps = ThinPlateSpline(source, points=source)
    np.testing.assert_allclose(tps.warp_points(target), target, atol=1e-10)
    np.testing.assert_allclose(tps.warp(source, target), target, atol=1e-10)


def test_an_affine_target_gives_an_affine_warp():
    source = anchors(2)
    matrix = np.array([[1.1, 0.2, -0.1], [0.05, 0.9, 0.3], [-0.2, 0.1, 1.3]])
    shift = np.array([3.0, -2.0, 0.5])
    points = np.random.default_rng(3).normal(0.0, 8.0, (500, 3))
    tps = ThinPlateSpline(source, points=points)
    np.testing.assert_allclose(tps.warp_points(source @ matrix.T + shift), points @ matrix.T + shift, atol=1e-9)
    np.testing.assert_allclose(tps.coefficients(source @ matrix.T + shift)[:60], 0.0, atol=1e-10)


def test_cached_equals_a_naive_solve():
    source = anchors(4)
    target = source + np.random.default_rng(5).normal(0, 0.5, source.shape)
    points = np.random.default_rng(6).normal(0.0, 6.0, (300, 3))
    cached = ThinPlateSpline(source, points=points).warp_points(target)
    np.testing.assert_allclose(cached, naive_tps(source, target, points), atol=1e-9)


def test_identity_target_leaves_points_in_place():
    source = anchors(7)
    points = np.random.default_rng(8).normal(0.0, 6.0, (200, 3))
    np.testing.assert_allclose(ThinPlateSpline(source, points=points).warp_points(source), points, atol=1e-9)


def test_singular_anchors_are_refused():
    planar = anchors(9)
    planar[:, 2] = 0.0
    with pytest.raises(ValueError, match="singular"):
        ThinPlateSpline(planar)
    duplicated = anchors(10)
    duplicated[1] = duplicated[0]
    with pytest.raises(ValueError, match="singular"):
        ThinPlateSpline(duplicated)


def test_bad_shapes_name_the_argument():
    with pytest.raises(ValueError, match="anchors"):
        ThinPlateSpline(np.zeros((10, 2)))
    tps = ThinPlateSpline(anchors(), points=anchors())
    with pytest.raises(ValueError, match="targets"):
        tps.warp_points(np.zeros((59, 3)))
    with pytest.raises(ValueError, match="no dense points"):
        ThinPlateSpline(anchors()).warp_points(anchors())
