"""Scaled-orthographic pose: recovery, rotation validity, conventions."""

import numpy as np
import pytest

from stream_cari.fitting.camera import estimate_pose, nearest_rotation
from stream_cari.types import Pose, rotation_from_euler


def cloud(seed=0, count=60):
    return np.random.default_rng(seed).normal(0.0, 5.0, (count, 3))


@pytest.mark.parametrize("angles", [(0, 0, 0), (35, -15, 8), (-40, 20, -10), (10, 5, 170)])
def test_recovers_a_synthetic_pose(angles):
    points = cloud()
    truth = Pose(rotation_from_euler(*angles), np.array([311.0, 207.0]), 23.5)
    estimate = estimate_pose(truth.project(points), points)
    np.testing.assert_allclose(estimate.rotation, truth.rotation, atol=1e-9)
    np.testing.assert_allclose(estimate.translation, truth.translation, atol=1e-7)
    assert estimate.scale == pytest.approx(truth.scale, rel=1e-10)


def test_rotation_is_orthonormal_with_determinant_plus_one_under_noise():
    points = cloud(1)
    truth = Pose(rotation_from_euler(25, 10, -5), np.array([100.0, 80.0]), 12.0)
    noisy = truth.project(points) + np.random.default_rng(2).normal(0, 3.0, (60, 2))
    rotation = estimate_pose(noisy, points).rotation
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)


def test_image_convention_is_pinned():
    # Identity rotation: model +x (the subject's left) goes right in the image, model +y (up) goes up,
    # i.e. to smaller row numbers, and depth does not move the point (orthographic).
    pose = Pose(np.eye(3), np.array([100.0, 50.0]), 2.0)
    projected = pose.project(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 7]], dtype=float))
    np.testing.assert_array_equal(projected, [[100, 50], [102, 50], [100, 48], [100, 50]])


def test_projection_is_s_pi_r_x_plus_t_and_its_matrix_cannot_be_changed():
    pose = Pose(rotation_from_euler(20, -8, 3), np.array([40.0, 30.0]), 3.5)
    points = cloud(3, 10)
    flip = np.diag([1.0, -1.0, 1.0])[:2]
    expected = pose.scale * (flip @ pose.rotation @ points.T).T + pose.translation
    np.testing.assert_allclose(pose.project(points), expected, atol=1e-12)
    with pytest.raises(ValueError, match="read-only"):
        pose.projection_matrix()[0, 0] = 0.0


def test_positive_yaw_turns_the_face_towards_image_right():
    nose = np.array([[0.0, 0.0, 10.0]])
    pose = Pose(rotation_from_euler(30, 0, 0), np.zeros(2), 1.0)
    assert pose.project(nose)[0, 0] > 0
    assert pose.euler_degrees() == pytest.approx((30.0, 0.0, 0.0))


def test_euler_round_trip():
    pose = Pose(rotation_from_euler(-33.0, 12.5, 4.0), np.zeros(2), 1.0)
    assert pose.euler_degrees() == pytest.approx((-33.0, 12.5, 4.0))


def test_nearest_rotation_fixes_a_reflection():
    reflected = np.diag([1.0, 1.0, -1.0]) * 1.01
    rotation = nearest_rotation(reflected)
    assert np.linalg.det(rotation) == pytest.approx(1.0)


def svd_nearest_rotation(matrix):
    u, _, vt = np.linalg.svd(matrix)
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


@pytest.mark.parametrize("noise", [0.0, 1e-6, 1e-3, 0.05, 0.3])
def test_nearest_rotation_equals_the_svd_solution(noise):
    # The Newton iteration for near rotations, the SVD for the rest: the same answer either way.
    rng = np.random.default_rng(4)
    for _ in range(200):
        matrix = rotation_from_euler(*rng.uniform(-170, 170, 3)) + rng.normal(0.0, noise, (3, 3))
        rotation = nearest_rotation(matrix)
        np.testing.assert_allclose(rotation, svd_nearest_rotation(matrix), atol=1e-12)
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)


def test_nearest_rotation_of_a_singular_matrix_is_a_rotation():
    rotation = nearest_rotation(np.diag([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)


def test_zero_weights_drop_points():
    points = cloud(3)
    truth = Pose(rotation_from_euler(15, 5, 0), np.array([50.0, 60.0]), 8.0)
    image = truth.project(points)
    image[:10] += 500.0
    weights = np.ones(60)
    weights[:10] = 0.0
    np.testing.assert_allclose(estimate_pose(image, points, weights).rotation, truth.rotation, atol=1e-9)


def test_bad_shapes_name_the_argument():
    with pytest.raises(ValueError, match="image_points"):
        estimate_pose(np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="model_points"):
        estimate_pose(np.zeros((5, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="at least 4"):
        estimate_pose(np.zeros((3, 2)), np.zeros((3, 3)))
