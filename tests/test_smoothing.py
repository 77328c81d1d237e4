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
