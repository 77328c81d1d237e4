import numpy as np
import pytest

from stream_cari.config import SmoothingConfig
from stream_cari.errors import InputError
from stream_cari.fitting.smoothing import OneEuroFilter, smoothing_factor


def test_smoothing_factor_matches_the_formula():
    # α = 1 / (1 + τ/Δt), τ = 1 / (2π f): f = 1 Hz at 30 fps.
    assert smoothing_factor(1.0, 1 / 30) == pytest.approx(1 / (1 + 30 / (2 * np.pi)))


def test_first_sample_passes_and_constant_stays_constant():
    points = np.array([[10.0, 20.0], [30.0, 40.0]])
    smoother = OneEuroFilter()
    for i in range(10):
        np.testing.assert_allclose(smoother(points, i / 30, 50.0), points)


def test_noise_on_a_still_point_is_reduced_a_lot():
    rng = np.random.default_rng(0)
    # 0.3 px noise on an 80 px eye distance: the raw network's level on a still head.
    noisy = 100.0 + rng.normal(0, 0.3, (300, 5, 2))
    smoother = OneEuroFilter()
    out = np.stack([smoother(p, i / 30, 80.0) for i, p in enumerate(noisy)])
    assert out[30:].std() < 0.6 * noisy[30:].std()


def test_fast_motion_is_followed_with_little_lag():
    smoother = OneEuroFilter()
    positions = [np.array([[200.0 * t, 0.0]]) for t in np.arange(60) / 30]  # 200 px/s, eye 60 px
    out = [smoother(p, i / 30, 60.0) for i, p in enumerate(positions)]
    assert abs(out[-1][0, 0] - positions[-1][0, 0]) < 10.0


def test_output_depends_only_on_the_past():
    rng = np.random.default_rng(1)
    samples = rng.normal(0, 1, (40, 3, 2))
    a, b = OneEuroFilter(), OneEuroFilter()
    full = [a(s, i / 30, 10.0) for i, s in enumerate(samples)]
    changed = samples.copy()
    changed[20:] += 50.0
    prefix = [b(s, i / 30, 10.0) for i, s in enumerate(changed)]
    np.testing.assert_array_equal(np.stack(full[:20]), np.stack(prefix[:20]))


def test_reset_forgets_history_and_time_must_not_go_back():
    smoother = OneEuroFilter()
    smoother(np.zeros((1, 2)), 1.0, 1.0)
    with pytest.raises(ValueError, match="timestamp_s"):
        smoother(np.zeros((1, 2)), 0.5, 1.0)
    smoother.reset()
    np.testing.assert_array_equal(smoother(np.ones((1, 2)), 0.0, 1.0), np.ones((1, 2)))


def test_config_rejects_bad_values():
    with pytest.raises(InputError, match="min_cutoff_hz"):
        SmoothingConfig(min_cutoff_hz=0)
    with pytest.raises(InputError, match="beta"):
        SmoothingConfig(beta=-1)


def test_pose_smoother_damps_alternation_even_with_scale_jitter():
    from stream_cari.fitting.smoothing import PoseExpressionSmoother

    smoother = PoseExpressionSmoother()
    outputs = []
    for frame in range(60):
        sign = (-1) ** frame
        # Translation and scale both flicker by a fraction of a percent, as a fit on a still head does.
        out = smoother(np.eye(3), np.array([281.5 + 0.17 * sign, 209.0]), 8.9 * (1 + 0.002 * sign),
                       np.full(5, 0.3 + 0.02 * sign), frame / 30)
        outputs.append((out[1][0], out[2], out[3][0]))
    late = np.array(outputs[40:])
    assert np.abs(np.diff(late[:, 0])).max() < 0.05, "translation: 0.34 px in, well under 0.05 out"
    assert np.abs(np.diff(late[:, 2])).max() < 0.03, "expression: damped less, to keep up with speech"
    np.testing.assert_allclose(late[:, 0].mean(), 281.5, atol=0.05)


def test_pose_smoother_passes_the_first_sample_and_resets():
    from stream_cari.fitting.smoothing import PoseExpressionSmoother

    smoother = PoseExpressionSmoother()
    rotation, translation, scale, expression = smoother(np.eye(3), np.array([10.0, 20.0]), 3.0, np.ones(2), 0.0)
    np.testing.assert_allclose(translation, [10, 20])
    assert scale == pytest.approx(3.0)
    smoother(np.eye(3), np.array([50.0, 20.0]), 3.0, np.ones(2), 0.03)
    smoother.reset()
    _, translation, _, _ = smoother(np.eye(3), np.array([90.0, 20.0]), 3.0, np.ones(2), 0.06)
    np.testing.assert_allclose(translation, [90, 20])
