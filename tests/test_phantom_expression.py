"""The phantom-expression benchmark's own arithmetic: the turn it draws and the sideways jaw it measures."""

import numpy as np

from benchmarks.phantom_expression import TURN_DEG, sideways_with_yaw, turning_poses
from stream_cari.types import Pose, rotation_from_euler

NAMES = ("jawLeft", "jawRight", "mouthLeft", "mouthRight", "jawOpen")


def test_the_turn_swings_about_the_heads_own_axis_to_both_sides_and_back():
    start = Pose(rotation_from_euler(-8.0, 12.0, 3.0), np.array([300.0, 200.0]), 9.0)
    poses = turning_poses(start, 120)
    assert len(poses) == 120
    np.testing.assert_allclose(poses[0].rotation, start.rotation, atol=1e-12)
    # The swing is the rotation from the start's frame: the head's own yaw, whatever its pitch and roll.
    swings = [np.degrees(np.arcsin((start.rotation.T @ pose.rotation)[0, 2])) for pose in poses]
    assert abs(max(swings) - TURN_DEG) < 1e-9 and abs(min(swings) + TURN_DEG) < 1e-9
    assert all(np.array_equal(pose.translation, start.translation) and pose.scale == start.scale for pose in poses)


def test_a_jaw_that_goes_sideways_with_the_yaw_is_measured_and_one_that_does_not_is_not():
    yaws = np.linspace(-20.0, 20.0, 41)
    rng = np.random.default_rng(0)
    expressions = np.zeros((yaws.size, len(NAMES)))
    # The jaw right by 0.1 per 10° of yaw (left when turned the other way); the mouth talks at random.
    expressions[:, 1] = np.maximum(0.01 * yaws, 0.0)
    expressions[:, 0] = np.maximum(-0.01 * yaws, 0.0)
    expressions[:, 3] = rng.uniform(0.0, 0.3, yaws.size)
    figures = sideways_with_yaw(expressions, yaws, NAMES)
    assert abs(figures["jaw_per_10deg"] - 0.1) < 1e-9 and abs(figures["jaw_yaw_correlation"] - 1.0) < 1e-9
    assert abs(figures["mouth_yaw_correlation"]) < 0.4
    still = sideways_with_yaw(np.zeros((yaws.size, len(NAMES))), yaws, NAMES)
    assert still["jaw_per_10deg"] == 0.0 and still["jaw_yaw_correlation"] is None
    # A head that barely turns gives no slope: its mouth's own moves would make it.
    barely = sideways_with_yaw(expressions, yaws / 8.0, NAMES)
    assert barely["jaw_per_10deg"] is None and barely["mouth_yaw_correlation"] is None
    assert barely["yaw_range_deg"] == [-2.5, 2.5]
